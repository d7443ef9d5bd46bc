<?xml version="1.0" encoding="UTF-8"?>
<!-- Crossings: the zebra at Z (priority: vehicles yield to whoever is on it) and one on every arm of J
     (signalised with J's program). -->
<connections>
    <crossing node="Z" edges="Z_J J_Z" priority="true" width="4.0"/>
    <crossing node="J" edges="J_E E_J" width="4.0"/>
    <crossing node="J" edges="J_Z Z_J" width="4.0"/>
    <crossing node="J" edges="J_N N_J" width="4.0"/>
    <crossing node="J" edges="J_S S_J" width="4.0"/>
</connections>
