<?xml version="1.0" encoding="UTF-8"?>
<!-- An urban street west to east: a zebra crossing mid-block at Z (pedestrians have priority), then a
     signalised junction J with a crossing on every arm. -->
<nodes>
    <node id="W" x="-250.0" y="0.0"    type="priority"/>
    <node id="Z" x="0.0"    y="0.0"    type="priority"/>
    <node id="J" x="150.0"  y="0.0"    type="traffic_light" tl="J"/>
    <node id="E" x="350.0"  y="0.0"    type="priority"/>
    <node id="N" x="150.0"  y="150.0"  type="priority"/>
    <node id="S" x="150.0"  y="-150.0" type="priority"/>
</nodes>
