<?xml version="1.0" encoding="UTF-8"?>
<!-- Read after SUMO's osmNetconvert.typ.xml: the race track as a two-lane road for cars at 100 km/h
     (SUMO's map allows only "vip" vehicles on a raceway, at 300 km/h). -->
<types>
    <type id="highway.raceway" numLanes="2" speed="27.78" priority="15" oneway="false" allow="passenger vip"/>
</types>
