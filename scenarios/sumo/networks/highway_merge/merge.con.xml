<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <connection from="main_in" to="merge" fromLane="0" toLane="1"/>
    <connection from="main_in" to="merge" fromLane="1" toLane="2"/>
    <connection from="main_in" to="merge" fromLane="2" toLane="3"/>
    <connection from="ramp"    to="merge" fromLane="0" toLane="0"/>
    <!-- lane 0 of "merge" (the acceleration lane) has no successor: vehicles must change lanes -->
    <connection from="merge" to="main_out" fromLane="1" toLane="0"/>
    <connection from="merge" to="main_out" fromLane="2" toLane="1"/>
    <connection from="merge" to="main_out" fromLane="3" toLane="2"/>
</connections>
