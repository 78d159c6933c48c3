<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName="mimo_cstr"
  guid="{9d3b7c14-6e2a-4f08-b7c5-4d494d4f4353}"
  description="Jacketed CSTR, A -> B, first order (Zhuge and Ierapetritou 2015, eqs. 58-59, Table 5). Time in hours."
  generationTool="orchestrator export"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">

  <ModelExchange modelIdentifier="mimo_cstr" canGetAndSetFMUstate="true" canSerializeFMUstate="true">
    <SourceFiles>
      <File name="glue.c"/>
      <File name="model.c"/>
    </SourceFiles>
  </ModelExchange>

  <CoSimulation modelIdentifier="mimo_cstr" canHandleVariableCommunicationStepSize="true"
    canGetAndSetFMUstate="true" canSerializeFMUstate="true">
    <SourceFiles>
      <File name="glue.c"/>
      <File name="model.c"/>
    </SourceFiles>
  </CoSimulation>

  <UnitDefinitions>
    <Unit name="1/h"><BaseUnit s="-1" factor="2.777777777777778e-04"/></Unit>
    <Unit name="K"><BaseUnit K="1"/></Unit>
    <Unit name="K/h"><BaseUnit K="1" s="-1" factor="2.777777777777778e-04"/></Unit>
    <Unit name="m3"><BaseUnit m="3"/></Unit>
    <Unit name="m3/h"><BaseUnit m="3" s="-1" factor="2.777777777777778e-04"/></Unit>
    <Unit name="mol/L"><BaseUnit m="-3" mol="1" factor="1000"/></Unit>
    <Unit name="mol/(L.h)"><BaseUnit m="-3" s="-1" mol="1" factor="0.2777777777777778"/></Unit>
    <Unit name="kJ/kmol"><BaseUnit kg="1" m="2" s="-2" mol="-1"/></Unit>
    <Unit name="kg/m3"><BaseUnit kg="1" m="-3"/></Unit>
    <Unit name="kJ/(kg.K)"><BaseUnit m="2" s="-2" K="-1" factor="1000"/></Unit>
  </UnitDefinitions>

  <DefaultExperiment startTime="0" stopTime="1" stepSize="0.02" tolerance="1e-08"/>

  <ModelVariables>
    <!-- 1 --><ScalarVariable name="C_b" valueReference="0" description="Concentration of the product B (state)"
      causality="output" variability="continuous" initial="exact">
      <Real unit="mol/L" start="1" min="0"/>
    </ScalarVariable>
    <!-- 2 --><ScalarVariable name="T_l" valueReference="1" description="Reactor temperature (state)"
      causality="output" variability="continuous" initial="exact">
      <Real unit="K" start="290" min="0" nominal="300"/>
    </ScalarVariable>
    <!-- 3 --><ScalarVariable name="der(C_b)" valueReference="2" causality="local" variability="continuous">
      <Real unit="mol/(L.h)" derivative="1"/>
    </ScalarVariable>
    <!-- 4 --><ScalarVariable name="der(T_l)" valueReference="3" causality="local" variability="continuous">
      <Real unit="K/h" derivative="2"/>
    </ScalarVariable>
    <!-- 5 --><ScalarVariable name="F_l" valueReference="4" description="Liquid feed flow (manipulated input)"
      causality="input" variability="continuous">
      <Real unit="m3/h" start="1829" min="0"/>
    </ScalarVariable>
    <!-- 6 --><ScalarVariable name="F_c" valueReference="5" description="Coolant flow (manipulated input)"
      causality="input" variability="continuous">
      <Real unit="m3/h" start="774" min="0"/>
    </ScalarVariable>
    <!-- 7 --><ScalarVariable name="C_a0" valueReference="6" description="Feed concentration of A (feed condition)"
      causality="input" variability="continuous">
      <Real unit="mol/L" start="4" min="0"/>
    </ScalarVariable>
    <!-- 8 --><ScalarVariable name="T_l0" valueReference="7" description="Feed temperature (feed condition)"
      causality="input" variability="continuous">
      <Real unit="K" start="283" min="0"/>
    </ScalarVariable>
    <!-- 9 --><ScalarVariable name="T_c0" valueReference="8" description="Coolant inlet temperature (feed condition)"
      causality="input" variability="continuous">
      <Real unit="K" start="273" min="0"/>
    </ScalarVariable>
    <!-- 10 --><ScalarVariable name="d_C_b" valueReference="9" description="Additive disturbance on dC_b/dt"
      causality="input" variability="continuous">
      <Real unit="mol/(L.h)" start="0"/>
    </ScalarVariable>
    <!-- 11 --><ScalarVariable name="d_T_l" valueReference="10" description="Additive disturbance on dT_l/dt"
      causality="input" variability="continuous">
      <Real unit="K/h" start="0"/>
    </ScalarVariable>
    <!-- 12 --><ScalarVariable name="k" valueReference="11" description="Rate constant (Table 5: 26; 25.4 makes Table 4 consistent)"
      causality="parameter" variability="fixed">
      <Real unit="1/h" start="25.4"/>
    </ScalarVariable>
    <!-- 13 --><ScalarVariable name="H" valueReference="12" description="Heat of reaction (released)"
      causality="parameter" variability="fixed">
      <Real unit="kJ/kmol" start="70000"/>
    </ScalarVariable>
    <!-- 14 --><ScalarVariable name="rho" valueReference="13" description="Density of the liquid"
      causality="parameter" variability="fixed">
      <Real unit="kg/m3" start="800" min="0"/>
    </ScalarVariable>
    <!-- 15 --><ScalarVariable name="rho_c" valueReference="14" description="Density of the coolant"
      causality="parameter" variability="fixed">
      <Real unit="kg/m3" start="1000" min="0"/>
    </ScalarVariable>
    <!-- 16 --><ScalarVariable name="Cp" valueReference="15" description="Heat capacity of the liquid"
      causality="parameter" variability="fixed">
      <Real unit="kJ/(kg.K)" start="3" min="0"/>
    </ScalarVariable>
    <!-- 17 --><ScalarVariable name="Cp_c" valueReference="16" description="Heat capacity of the coolant"
      causality="parameter" variability="fixed">
      <Real unit="kJ/(kg.K)" start="4.19" min="0"/>
    </ScalarVariable>
    <!-- 18 --><ScalarVariable name="V" valueReference="17" description="Reactor volume"
      causality="parameter" variability="fixed">
      <Real unit="m3" start="24" min="0"/>
    </ScalarVariable>
    <!-- 19 --><ScalarVariable name="T_c" valueReference="18" description="Coolant outlet temperature"
      causality="parameter" variability="fixed">
      <Real unit="K" start="303" min="0"/>
    </ScalarVariable>
  </ModelVariables>

  <ModelStructure>
    <Outputs>
      <Unknown index="1"/>
      <Unknown index="2"/>
    </Outputs>
    <Derivatives>
      <Unknown index="3"/>
      <Unknown index="4"/>
    </Derivatives>
    <InitialUnknowns>
      <Unknown index="3"/>
      <Unknown index="4"/>
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
