<?xml version="1.0" encoding="UTF-8"?>
<!-- Ring edges run counter-clockwise (right-hand traffic): ring_<from>_<to>. -->
<edges>
    <edge id="E_in"  from="E" to="R_E" numLanes="1" speed="13.89" width="3.5" priority="1"/>
    <edge id="E_out" from="R_E" to="E" numLanes="1" speed="13.89" width="3.5" priority="1"/>
    <edge id="N_in"  from="N" to="R_N" numLanes="1" speed="13.89" width="3.5" priority="1"/>
    <edge id="N_out" from="R_N" to="N" numLanes="1" speed="13.89" width="3.5" priority="1"/>
    <edge id="W_in"  from="W" to="R_W" numLanes="1" speed="13.89" width="3.5" priority="1"/>
    <edge id="W_out" from="R_W" to="W" numLanes="1" speed="13.89" width="3.5" priority="1"/>
    <edge id="S_in"  from="S" to="R_S" numLanes="1" speed="13.89" width="3.5" priority="1"/>
    <edge id="S_out" from="R_S" to="S" numLanes="1" speed="13.89" width="3.5" priority="1"/>
    <edge id="ring_E_N" from="R_E" to="R_N" numLanes="1" speed="8.33" width="4.0" priority="2" shape="30.00,0.00 29.54,5.21 28.19,10.26 25.98,15.00 22.98,19.28 19.28,22.98 15.00,25.98 10.26,28.19 5.21,29.54 0.00,30.00"/>
    <edge id="ring_N_W" from="R_N" to="R_W" numLanes="1" speed="8.33" width="4.0" priority="2" shape="0.00,30.00 -5.21,29.54 -10.26,28.19 -15.00,25.98 -19.28,22.98 -22.98,19.28 -25.98,15.00 -28.19,10.26 -29.54,5.21 -30.00,0.00"/>
    <edge id="ring_W_S" from="R_W" to="R_S" numLanes="1" speed="8.33" width="4.0" priority="2" shape="-30.00,0.00 -29.54,-5.21 -28.19,-10.26 -25.98,-15.00 -22.98,-19.28 -19.28,-22.98 -15.00,-25.98 -10.26,-28.19 -5.21,-29.54 0.00,-30.00"/>
    <edge id="ring_S_E" from="R_S" to="R_E" numLanes="1" speed="8.33" width="4.0" priority="2" shape="0.00,-30.00 5.21,-29.54 10.26,-28.19 15.00,-25.98 19.28,-22.98 22.98,-19.28 25.98,-15.00 28.19,-10.26 29.54,-5.21 30.00,0.00"/>
</edges>
