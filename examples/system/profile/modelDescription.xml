<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="profile" guid="{5b1c7a4e-3d2f-4e61-9a8b-0c1d2e3f4a5b}"
    description="load profile x(t) = offset + amplitude sin(2 pi frequency t) for the dcmg system examples"
    generationTool="hand-written (examples/system/profile)" variableNamingConvention="flat"
    numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="profile" canHandleVariableCommunicationStepSize="true"
      canGetAndSetFMUstate="false" canSerializeFMUstate="false"/>
  <UnitDefinitions>
    <Unit name="Hz"><BaseUnit s="-1"/></Unit>
  </UnitDefinitions>
  <DefaultExperiment startTime="0" stopTime="2" stepSize="1e-3"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="output" variability="continuous"
        initial="calculated" description="the profile (dimensionless; scale it in the connection)">
      <Real/>
    </ScalarVariable>
    <ScalarVariable name="offset" valueReference="1" causality="parameter" variability="tunable"
        initial="exact" description="mean of x">
      <Real start="0"/>
    </ScalarVariable>
    <ScalarVariable name="amplitude" valueReference="2" causality="parameter" variability="tunable"
        initial="exact" description="amplitude of the sine">
      <Real start="1.5015"/>
    </ScalarVariable>
    <ScalarVariable name="frequency" valueReference="3" causality="parameter" variability="tunable"
        initial="exact" description="frequency of the sine">
      <Real unit="Hz" start="1"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="1" dependencies=""/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="1"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
