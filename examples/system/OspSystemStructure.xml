<?xml version="1.0" encoding="UTF-8"?>
<!-- The system of SystemStructure.ssd for libcosim's OSP loader: the same FMUs (next to this
     file as microgrid.fmu and profile.fmu), DG1.load.I = 3 + 2 x(t) through an OSP
     LinearTransformation function, control.mode = 2 (droop) as an initial value. -->
<OspSystemStructure xmlns="http://opensimulationplatform.com/MSMI/OSPSystemStructure" version="0.1">
  <StartTime>0.0</StartTime>
  <BaseStepSize>0.001</BaseStepSize>
  <Algorithm>fixedStep</Algorithm>
  <Simulators>
    <Simulator name="profile" source="profile.fmu"/>
    <Simulator name="microgrid" source="microgrid.fmu">
      <InitialValues>
        <InitialValue variable="control.mode"><Integer value="2"/></InitialValue>
      </InitialValues>
    </Simulator>
  </Simulators>
  <Functions>
    <LinearTransformation name="current" factor="2.0" offset="3.0"/>
  </Functions>
  <Connections>
    <SignalConnection>
      <Variable simulator="profile" name="x"/>
      <Signal function="current" name="in"/>
    </SignalConnection>
    <SignalConnection>
      <Signal function="current" name="out"/>
      <Variable simulator="microgrid" name="DG1.load.I"/>
    </SignalConnection>
  </Connections>
</OspSystemStructure>
