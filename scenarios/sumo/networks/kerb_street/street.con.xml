<?xml version="1.0" encoding="UTF-8"?>
<connections>
    <crossing node="Z" edges="Z_E E_Z" priority="true" width="4.0"/>
</connections>
