<?xml version="1.0" encoding="UTF-8"?>
<!-- Approaches ("<arm>_in") have three lanes: 0 right + straight, 1 straight, 2 left only.
     Exits ("<arm>_out") have two lanes. -->
<edges>
    <edge id="N_in"  from="N" to="C" numLanes="3" speed="13.89" width="3.2"/>
    <edge id="S_in"  from="S" to="C" numLanes="3" speed="13.89" width="3.2"/>
    <edge id="E_in"  from="E" to="C" numLanes="3" speed="13.89" width="3.2"/>
    <edge id="W_in"  from="W" to="C" numLanes="3" speed="13.89" width="3.2"/>
    <edge id="N_out" from="C" to="N" numLanes="2" speed="13.89" width="3.2"/>
    <edge id="S_out" from="C" to="S" numLanes="2" speed="13.89" width="3.2"/>
    <edge id="E_out" from="C" to="E" numLanes="2" speed="13.89" width="3.2"/>
    <edge id="W_out" from="C" to="W" numLanes="2" speed="13.89" width="3.2"/>
</edges>
