<?xml version="1.0" encoding="UTF-8"?>
<!-- Per direction: a 2 m sidewalk (lane 0), a 2.2 m parking lane at the kerb that only parked cars use
     (SUMO vClass custom1; not a lane of the ego's map), and one 3.2 m car lane (lane 2). 13.89 m/s. -->
<edges>
    <edge id="W_Z" from="W" to="Z" numLanes="3" speed="13.89">
        <lane index="0" allow="pedestrian" width="2.0"/>
        <lane index="1" allow="custom1" width="2.2"/>
        <lane index="2" disallow="pedestrian custom1" width="3.2"/>
    </edge>
    <edge id="Z_E" from="Z" to="E" numLanes="3" speed="13.89">
        <lane index="0" allow="pedestrian" width="2.0"/>
        <lane index="1" allow="custom1" width="2.2"/>
        <lane index="2" disallow="pedestrian custom1" width="3.2"/>
    </edge>
    <edge id="E_Z" from="E" to="Z" numLanes="3" speed="13.89">
        <lane index="0" allow="pedestrian" width="2.0"/>
        <lane index="1" allow="custom1" width="2.2"/>
        <lane index="2" disallow="pedestrian custom1" width="3.2"/>
    </edge>
    <edge id="Z_W" from="Z" to="W" numLanes="3" speed="13.89">
        <lane index="0" allow="pedestrian" width="2.0"/>
        <lane index="1" allow="custom1" width="2.2"/>
        <lane index="2" disallow="pedestrian custom1" width="3.2"/>
    </edge>
</edges>
