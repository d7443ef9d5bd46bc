<?xml version="1.0" encoding="UTF-8"?>
<!-- A signalised crossing at the origin with 200 m arms and no turning lanes: netconvert's program then
     gives left turns a permissive green (they yield to the oncoming stream), never a protected phase. -->
<nodes>
    <node id="C" x="0.0"    y="0.0"    type="traffic_light" tl="C"/>
    <node id="N" x="0.0"    y="200.0"  type="priority"/>
    <node id="S" x="0.0"    y="-200.0" type="priority"/>
    <node id="E" x="200.0"  y="0.0"    type="priority"/>
    <node id="W" x="-200.0" y="0.0"    type="priority"/>
</nodes>
