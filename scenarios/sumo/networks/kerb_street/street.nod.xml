<?xml version="1.0" encoding="UTF-8"?>
<!-- A residential street west to east with a zebra crossing at Z (pedestrians have priority). -->
<nodes>
    <node id="W" x="-250.0" y="0.0" type="priority"/>
    <node id="Z" x="0.0"    y="0.0" type="priority"/>
    <node id="E" x="200.0"  y="0.0" type="priority"/>
</nodes>
