<?xml version="1.0" encoding="UTF-8"?>
<!-- Three-lane highway west->east with a one-lane on-ramp from the south-west joining an
     acceleration lane that ends (lane drop) 250 m after the merge point. -->
<nodes>
    <node id="hw_w"     x="0.0"    y="0.0"   type="priority"/>
    <node id="hw_merge" x="500.0"  y="0.0"   type="priority"/>
    <node id="hw_drop"  x="750.0"  y="0.0"   type="priority"/>
    <node id="hw_e"     x="1200.0" y="0.0"   type="priority"/>
    <node id="ramp_s"   x="150.0"  y="-90.0" type="priority"/>
</nodes>
