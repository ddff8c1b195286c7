<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="evsil_pi" guid="{5f6a1c2e-9b1d-4c1e-8d3a-e5c1f0a1b2c3}"
    description="PI speed controller (example of a foreign VCU FMU for evsil)" generationTool="hand-written C (examples/fmu-pi)"
    variableNamingConvention="flat" numberOfEventIndicators="0">
  <CoSimulation modelIdentifier="evsil_pi" canHandleVariableCommunicationStepSize="true"/>
  <UnitDefinitions>
    <Unit name="km/h"/>
    <Unit name="Nm"/>
  </UnitDefinitions>
  <DefaultExperiment startTime="0.0" stepSize="0.01"/>
  <ModelVariables>
    <ScalarVariable name="VehicleSpeed" valueReference="0" causality="input" variability="continuous"><Real unit="km/h" start="0"/></ScalarVariable>
    <ScalarVariable name="bench.target_speed_kmh" valueReference="1" causality="input" variability="continuous"><Real unit="km/h" start="0"/></ScalarVariable>
    <ScalarVariable name="MotorTorqueReq" valueReference="2" causality="output" variability="continuous" initial="calculated"><Real unit="Nm"/></ScalarVariable>
    <ScalarVariable name="HydBrakeTorqueReq" valueReference="3" causality="output" variability="continuous" initial="calculated"><Real unit="Nm"/></ScalarVariable>
    <ScalarVariable name="TargetSpeed" valueReference="4" causality="output" variability="continuous" initial="calculated"><Real unit="km/h"/></ScalarVariable>
    <ScalarVariable name="kp" valueReference="5" causality="parameter" variability="fixed" initial="exact"><Real start="400"/></ScalarVariable>
    <ScalarVariable name="ki" valueReference="6" causality="parameter" variability="fixed" initial="exact"><Real start="1000"/></ScalarVariable>
    <ScalarVariable name="torque_max" valueReference="7" causality="parameter" variability="fixed" initial="exact"><Real unit="Nm" start="500"/></ScalarVariable>
    <ScalarVariable name="brake_ratio" valueReference="8" causality="parameter" variability="fixed" initial="exact"><Real start="10"/></ScalarVariable>
    <ScalarVariable name="MotorTorqueMaxDrive" valueReference="9" causality="input" variability="continuous"><Real unit="Nm" start="0"/></ScalarVariable>
    <ScalarVariable name="MotorMode" valueReference="100" causality="output" variability="discrete" initial="calculated"><Integer/></ScalarVariable>
    <ScalarVariable name="VcuState" valueReference="101" causality="output" variability="discrete" initial="calculated"><Integer/></ScalarVariable>
  </ModelVariables>
  <ModelStructure>
    <Outputs>
      <Unknown index="3"/>
      <Unknown index="4"/>
      <Unknown index="5"/>
      <Unknown index="11"/>
      <Unknown index="12"/>
    </Outputs>
    <InitialUnknowns>
      <Unknown index="3"/>
      <Unknown index="4"/>
      <Unknown index="5"/>
      <Unknown index="11"/>
      <Unknown index="12"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
