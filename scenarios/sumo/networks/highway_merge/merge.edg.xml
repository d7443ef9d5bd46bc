<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="main_in"  from="hw_w"     to="hw_merge" numLanes="3" speed="30.0" width="3.5" priority="3"/>
    <edge id="merge"    from="hw_merge" to="hw_drop"  numLanes="4" speed="30.0" width="3.5" priority="3"/>
    <edge id="main_out" from="hw_drop"  to="hw_e"     numLanes="3" speed="30.0" width="3.5" priority="3"/>
    <edge id="ramp"     from="ramp_s"   to="hw_merge" numLanes="1" speed="22.0" width="3.5" priority="1"
          shape="150.0,-90.0 300.0,-40.0 420.0,-16.0 500.0,-10.5"/>
</edges>
