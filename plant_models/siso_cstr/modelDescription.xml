<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="siso_cstr"
  guid="{5f0c2a7e-1b9d-4c3e-9a51-51505f435354}"
  description="Isothermal CSTR, 3R -> P, rate k C_R^3 (Zhuge and Ierapetritou 2015, eqs. 55-56). Time in hours."
  generationTool="orchestrator export"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">

  <ModelExchange modelIdentifier="siso_cstr" canGetAndSetFMUstate="true" canSerializeFMUstate="true">
    <SourceFiles>
      <File name="glue.c"/>
      <File name="model.c"/>
    </SourceFiles>
  </ModelExchange>

  <CoSimulation modelIdentifier="siso_cstr" canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true" canSerializeFMUstate="true">
    <SourceFiles>
      <File name="glue.c"/>
      <File name="model.c"/>
    </SourceFiles>
  </CoSimulation>

  <UnitDefinitions>
    <Unit name="h"><BaseUnit s="1" factor="3600"/></Unit>
    <Unit name="L"><BaseUnit m="3" factor="0.001"/></Unit>
    <Unit name="L/h"><BaseUnit m="3" s="-1" factor="2.777777777777778e-07"/></Unit>
    <Unit name="mol/L"><BaseUnit m="-3" mol="1" factor="1000"/></Unit>
    <Unit name="mol/(L.h)"><BaseUnit m="-3" s="-1" mol="1" factor="0.2777777777777778"/></Unit>
    <Unit name="L2/(mol2.h)"><BaseUnit m="6" s="-1" mol="-2" factor="2.777777777777778e-10"/></Unit>
  </UnitDefinitions>

  <DefaultExperiment startTime="0" stopTime="10" stepSize="0.02" tolerance="1e-08"/>

  <ModelVariables>
    <!-- 1 --><ScalarVariable name="C_R" valueReference="0" description="Concentration of the reactant R in the reactor (state)"
      causality="output" variability="continuous" initial="exact">
      <Real unit="mol/L" start="0.5" min="0"/>
    </ScalarVariable>
    <!-- 2 --><ScalarVariable name="der(C_R)" valueReference="1" causality="local" variability="continuous">
      <Real unit="mol/(L.h)" derivative="1"/>
    </ScalarVariable>
    <!-- 3 --><ScalarVariable name="Q" valueReference="2" description="Feed flow rate (manipulated input)"
      causality="input" variability="continuous">
      <Real unit="L/h" start="2500" min="0"/>
    </ScalarVariable>
    <!-- 4 --><ScalarVariable name="C_0" valueReference="3" description="Concentration of R in the feed (feed condition)"
      causality="input" variability="continuous">
      <Real unit="mol/L" start="1" min="0"/>
    </ScalarVariable>
    <!-- 5 --><ScalarVariable name="d_C_R" valueReference="4" description="Additive disturbance on dC_R/dt"
      causality="input" variability="continuous">
      <Real unit="mol/(L.h)" start="0"/>
    </ScalarVariable>
    <!-- 6 --><ScalarVariable name="V" valueReference="5" description="Reactor volume"
      causality="parameter" variability="fixed">
      <Real unit="L" start="5000" min="0"/>
    </ScalarVariable>
    <!-- 7 --><ScalarVariable name="k" valueReference="6" description="Rate constant of -r_R = k C_R^3"
      causality="parameter" variability="fixed">
      <Real unit="L2/(mol2.h)" start="2"/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="1"/>
    </Outputs>
    <Derivatives>
      <Unknown index="2"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="2"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
