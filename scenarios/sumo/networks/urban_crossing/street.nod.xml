<?xml version="1.0" encoding="UTF-8"?>
<!-- An urban street west to east: a zebra crossing mid-block at Z (pedestrians have priority), then a
     signalised junction J with a crossing on every arm. J's corner radius of 6 m (netconvert's default is 4)
     keeps a right-turning car's body clear of the pedestrians waiting at the corner: with 4 m SUMO's driver
     passed within 0.45 m of one on tuning seeds 100-129 and hit one on seed 7024, with 6 m the closest is 1.1 m. -->
<nodes>
    <node id="W" x="-250.0" y="0.0"    type="priority"/>
    <node id="Z" x="0.0"    y="0.0"    type="priority"/>
    <node id="J" x="150.0"  y="0.0"    type="traffic_light" tl="J" radius="6.0"/>
    <node id="E" x="350.0"  y="0.0"    type="priority"/>
    <node id="N" x="150.0"  y="150.0"  type="priority"/>
    <node id="S" x="150.0"  y="-150.0" type="priority"/>
</nodes>
