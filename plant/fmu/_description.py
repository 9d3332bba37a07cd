"""``modelDescription.xml`` (FMI 2.0 and 3.0) and FMI 3.0's ``sources/buildDescription.xml``."""

from __future__ import annotations

from collections.abc import Sequence
from xml.sax.saxutils import quoteattr

from plant.fmu._build import MODEL_IDENTIFIER
from plant.fmu._variables import Var

GENERATION_TOOL = "pegvs plant.fmu"
UNITS = {
    # name: FMI BaseUnit exponents
    "m": {"m": 1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "s": {"s": 1},
    "rad": {"rad": 1},
}
EVALUATION_TOOL = "pegvs"


def _a(**attrs: object) -> str:
    parts = []
    for key, value in attrs.items():
        if value is None:
            continue
        if isinstance(value, bool):
            value = "true" if value else "false"
        elif isinstance(value, float):
            value = repr(value)
        parts.append(f" {key.rstrip('_')}={quoteattr(str(value))}")
    return "".join(parts)


def _units_xml(variables: Sequence[Var]) -> list[str]:
    used = sorted({v.unit for v in variables if v.unit})
    lines = ["  <UnitDefinitions>"]
    for name in used:
        lines.append(f"    <Unit{_a(name=name)}>")
        lines.append(f"      <BaseUnit{_a(**{k: str(e) for k, e in UNITS[name].items()})}/>")
        lines.append("    </Unit>")
    lines.append("  </UnitDefinitions>")
    return lines


def _initial(v: Var) -> str | None:
    if v.causality == "output":
        return "calculated"
    if v.causality == "parameter":
        return "exact"
    return None


def model_description_fmi2(
    *,
    model_name: str,
    guid: str,
    description: str,
    variables: Sequence[Var],
    timestep: float,
    source_files: Sequence[str],
) -> str:
    """The FMI 2.0 co-simulation model description."""
    vs = [v for v in variables if not v.fmi3_only and v.causality != "independent"]
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription"
        + _a(
            fmiVersion="2.0",
            modelName=model_name,
            guid=guid,
            description=description,
            generationTool=GENERATION_TOOL,
            variableNamingConvention="structured",
            numberOfEventIndicators="0",
        )
        + ">",
        "  <CoSimulation"
        + _a(
            modelIdentifier=MODEL_IDENTIFIER,
            canHandleVariableCommunicationStepSize=True,
            canGetAndSetFMUstate=True,
            canSerializeFMUstate=True,
            canNotUseMemoryManagementFunctions=True,
            providesDirectionalDerivative=False,
        )
        + ">",
        "    <SourceFiles>",
        *[f"      <File{_a(name=f)}/>" for f in source_files if f.endswith(".c")],
        "    </SourceFiles>",
        "  </CoSimulation>",
        *_units_xml(vs),
        "  <LogCategories>",
        f"    <Category{_a(name='logError', description='Errors')}/>",
        f"    <Category{_a(name='logWarning', description='Warnings (MuJoCo included)')}/>",
        f"    <Category{_a(name='logInfo', description='Debug information')}/>",
        "  </LogCategories>",
        f"  <DefaultExperiment{_a(startTime=0.0, stepSize=timestep)}/>",
        "  <VendorAnnotations>",
        f"    <Tool{_a(name=EVALUATION_TOOL)}>",
        "      <EvaluationOnly>",
        *[f"        <Variable{_a(name=v.name)}/>" for v in vs if v.evaluation_only],
        "      </EvaluationOnly>",
        "    </Tool>",
        "  </VendorAnnotations>",
        "  <ModelVariables>",
    ]
    index: dict[int, int] = {}
    for i, v in enumerate(vs, start=1):
        index[v.vr] = i
        head = "    <ScalarVariable" + _a(
            name=v.name,
            valueReference=v.vr,
            description=v.description,
            causality=v.causality,
            variability=v.variability,
            initial=_initial(v),
        )
        typed = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean"}[v.type]
        attrs: dict[str, object] = {}
        if v.type == "Real" and v.unit:
            attrs["unit"] = v.unit
        if v.start is not None:
            attrs["start"] = (
                ("true" if v.start else "false") if v.type == "Boolean" else _num(v.start)
            )
        if v.min is not None and v.type in ("Real", "Integer"):
            attrs["min"] = _num(v.min)
            attrs["max"] = _num(v.max)
        lines += [f"{head}>", f"      <{typed}{_a(**attrs)}/>"]
        if v.evaluation_only:
            lines += [
                "      <Annotations>",
                f"        <Tool{_a(name=EVALUATION_TOOL)}><EvaluationOnly/></Tool>",
                "      </Annotations>",
            ]
        lines.append("    </ScalarVariable>")
    lines.append("  </ModelVariables>")
    outputs = [v for v in vs if v.causality == "output"]
    lines.append("  <ModelStructure>")
    lines.append("    <Outputs>")
    lines += [f"      <Unknown{_a(index=index[v.vr], dependencies='')}/>" for v in outputs]
    lines.append("    </Outputs>")
    lines.append("    <InitialUnknowns>")
    lines += [f"      <Unknown{_a(index=index[v.vr])}/>" for v in outputs]
    lines.append("    </InitialUnknowns>")
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


def _num(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))  # type: ignore[arg-type]


def model_description_fmi3(
    *,
    model_name: str,
    guid: str,
    description: str,
    variables: Sequence[Var],
    timestep: float,
) -> str:
    """The FMI 3.0 co-simulation model description (cameras as UInt8 arrays and Binary)."""
    types = {
        "Real": "Float64",
        "Integer": "Int32",
        "Int64": "Int64",
        "Boolean": "Boolean",
        "UInt8": "UInt8",
        "Binary": "Binary",
    }
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        "<fmiModelDescription"
        + _a(
            fmiVersion="3.0",
            modelName=model_name,
            instantiationToken=guid,
            description=description,
            generationTool=GENERATION_TOOL,
            variableNamingConvention="structured",
        )
        + ">",
        "  <CoSimulation"
        + _a(
            modelIdentifier=MODEL_IDENTIFIER,
            canGetAndSetFMUState=True,
            canSerializeFMUState=True,
            canHandleVariableCommunicationStepSize=True,
            fixedInternalStepSize=timestep,
            hasEventMode=False,
        )
        + "/>",
        *_units_xml(variables),
        "  <LogCategories>",
        f"    <Category{_a(name='logError', description='Errors')}/>",
        f"    <Category{_a(name='logWarning', description='Warnings (MuJoCo included)')}/>",
        f"    <Category{_a(name='logInfo', description='Debug information')}/>",
        "  </LogCategories>",
        f"  <DefaultExperiment{_a(startTime=0.0, stepSize=timestep)}/>",
        "  <ModelVariables>",
    ]
    for v in variables:
        tag = types[v.type]
        attrs: dict[str, object] = {
            "name": v.name,
            "valueReference": v.vr,
            "description": v.description,
            "causality": v.causality,
            "variability": v.variability,
            "initial": _initial(v),
        }
        if tag == "Float64" and v.unit:
            attrs["unit"] = v.unit
        if v.start is not None:
            attrs["start"] = _num(v.start)
        if v.min is not None and tag in ("Float64", "Int32"):
            attrs["min"] = _num(v.min)
            attrs["max"] = _num(v.max)
        children: list[str] = []
        if v.evaluation_only:
            children += [
                "      <Annotations>",
                f"        <Annotation{_a(type=EVALUATION_TOOL)}><EvaluationOnly/></Annotation>",
                "      </Annotations>",
            ]
        children += [f"      <Dimension{_a(start=d)}/>" for d in v.dims]
        if children:
            lines += [f"    <{tag}{_a(**attrs)}>", *children, f"    </{tag}>"]
        else:
            lines.append(f"    <{tag}{_a(**attrs)}/>")
    lines.append("  </ModelVariables>")
    lines.append("  <ModelStructure>")
    outputs = [v for v in variables if v.causality == "output"]
    lines += [f"    <Output{_a(valueReference=v.vr, dependencies='')}/>" for v in outputs]
    lines += [f"    <InitialUnknown{_a(valueReference=v.vr)}/>" for v in outputs]
    lines.append("  </ModelStructure>")
    lines.append("</fmiModelDescription>")
    return "\n".join(lines) + "\n"


def build_description_fmi3(source_files: Sequence[str], mujoco_soname: str) -> str:
    """``sources/buildDescription.xml``: how to rebuild the binary from ``sources/``."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f"<fmiBuildDescription{_a(fmiVersion='3.0')}>",
        f"  <BuildConfiguration{_a(modelIdentifier=MODEL_IDENTIFIER)}>",
        f"    <SourceFileSet{_a(language='C99')}>",
        *[f"      <SourceFile{_a(name=f)}/>" for f in source_files if f.endswith(".c")],
        "    </SourceFileSet>",
        "    <Library"
        + _a(
            name="mujoco",
            version=mujoco_soname.removeprefix("libmujoco.so."),
            external=True,
            description=f"MuJoCo C library (the mujoco wheel: include/ and {mujoco_soname})",
        )
        + "/>",
        "  </BuildConfiguration>",
        "</fmiBuildDescription>",
    ]
    return "\n".join(lines) + "\n"
