<?xml version="1.0" encoding="UTF-8"?>
<!-- Read after SUMO's osmNetconvert.typ.xml: the race track as a two-lane road for cars at 60 km/h
     (SUMO's map allows only "vip" vehicles on a raceway, at 300 km/h). SUMO's driver keeps a lane's speed limit
     through its bends: at 100 km/h it failed comfort in 30 of 40 episodes on tuning seeds 100-139. -->
<types>
    <type id="highway.raceway" numLanes="2" speed="16.67" priority="15" oneway="false" allow="passenger vip"/>
</types>
