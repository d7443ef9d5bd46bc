<?xml version="1.0" encoding="UTF-8"?>
<!-- Single-lane roundabout (radius 30 m) at the origin with four two-way arms of 170 m. -->
<nodes>
    <node id="R_E" x="30.00" y="0.00" type="priority"/>
    <node id="E" x="200.00" y="0.00" type="priority"/>
    <node id="R_N" x="0.00" y="30.00" type="priority"/>
    <node id="N" x="0.00" y="200.00" type="priority"/>
    <node id="R_W" x="-30.00" y="0.00" type="priority"/>
    <node id="W" x="-200.00" y="0.00" type="priority"/>
    <node id="R_S" x="0.00" y="-30.00" type="priority"/>
    <node id="S" x="0.00" y="-200.00" type="priority"/>
</nodes>
