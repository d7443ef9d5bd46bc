<?xml version="1.0" encoding="UTF-8"?>
<!-- Two lanes per direction, 3.2 m, 13.89 m/s; lane 1 (left) takes the left turn, lane 0 the right. -->
<edges>
    <edge id="N_in"  from="N" to="C" numLanes="2" speed="13.89" width="3.2"/>
    <edge id="S_in"  from="S" to="C" numLanes="2" speed="13.89" width="3.2"/>
    <edge id="E_in"  from="E" to="C" numLanes="2" speed="13.89" width="3.2"/>
    <edge id="W_in"  from="W" to="C" numLanes="2" speed="13.89" width="3.2"/>
    <edge id="N_out" from="C" to="N" numLanes="2" speed="13.89" width="3.2"/>
    <edge id="S_out" from="C" to="S" numLanes="2" speed="13.89" width="3.2"/>
    <edge id="E_out" from="C" to="E" numLanes="2" speed="13.89" width="3.2"/>
    <edge id="W_out" from="C" to="W" numLanes="2" speed="13.89" width="3.2"/>
</edges>
