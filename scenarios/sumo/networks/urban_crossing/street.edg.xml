<?xml version="1.0" encoding="UTF-8"?>
<!-- Main street (W - Z - J - E): per direction a 2 m sidewalk (lane 0), a 1.5 m bike lane (lane 1) and one
     3.2 m car lane (2), so no car changes lanes in front of a crossing. Side street (N - J - S): a sidewalk
     and a car lane per direction. 13.89 m/s. -->
<edges>
    <edge id="W_Z" from="W" to="Z" numLanes="1" speed="13.89" width="3.2" sidewalkWidth="2.0" bikeLaneWidth="1.5"/>
    <edge id="Z_J" from="Z" to="J" numLanes="1" speed="13.89" width="3.2" sidewalkWidth="2.0" bikeLaneWidth="1.5"/>
    <edge id="J_E" from="J" to="E" numLanes="1" speed="13.89" width="3.2" sidewalkWidth="2.0" bikeLaneWidth="1.5"/>
    <edge id="E_J" from="E" to="J" numLanes="1" speed="13.89" width="3.2" sidewalkWidth="2.0" bikeLaneWidth="1.5"/>
    <edge id="J_Z" from="J" to="Z" numLanes="1" speed="13.89" width="3.2" sidewalkWidth="2.0" bikeLaneWidth="1.5"/>
    <edge id="Z_W" from="Z" to="W" numLanes="1" speed="13.89" width="3.2" sidewalkWidth="2.0" bikeLaneWidth="1.5"/>
    <edge id="N_J" from="N" to="J" numLanes="1" speed="13.89" width="3.2" sidewalkWidth="2.0"/>
    <edge id="J_N" from="J" to="N" numLanes="1" speed="13.89" width="3.2" sidewalkWidth="2.0"/>
    <edge id="S_J" from="S" to="J" numLanes="1" speed="13.89" width="3.2" sidewalkWidth="2.0"/>
    <edge id="J_S" from="J" to="S" numLanes="1" speed="13.89" width="3.2" sidewalkWidth="2.0"/>
</edges>
