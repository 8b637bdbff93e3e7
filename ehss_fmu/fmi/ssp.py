"""SSP sources: the system description and the ``.ssv`` parameter sets, generated.

The committed files in ``ssp/`` are the output of :func:`sources` (``ehss generate``); a
test checks that they equal what the tables and dataclasses generate, so they cannot
drift.

* ``SystemStructure.ssd`` - ``controller`` and ``plant`` wired in a loop (Jacobi, 1 ms,
  2 s), every FMU input/output a connector, ``plant_nominal.ssv`` bound to the plant and
  ``controller_ndo_anc.ssv`` to the controller. It uses the forms both fmpy's SSP 1.0
  schema check and libcosim accept: prefixed namespaces, a type child on every
  connector, the OSP step-size annotation, parameter names relative to the component.
* ``plant_nominal.ssv`` - every plant parameter at its default.
* ``plant_uncertain.ssv`` - the paper's condition: parameters perturbed by up to 10 %
  (seed 0) and friction, load and flow disturbances on.
* ``controller_<algorithm>.ssv`` - ``algorithm`` and that algorithm's tuned gains.
* ``controller_<algorithm>_rig.ssv`` - the same with the rig gains (``rig_gains``) and
  ``velocity_source = estimated``: what ``ehss compare --scenario rig`` runs.
* ``SystemStructure_rig.ssd`` - the virtual rig (docs/rig.md): the controller reads the
  plant's measured outputs, ``plant.y_m -> controller.y`` and ``plant.p_L_m ->
  controller.p_L`` (``v`` and ``u`` as above), ``plant_rig.ssv`` bound to the plant and
  ``controller_ndo_anc_rig.ssv`` to the controller.
  ``ehss build`` packs it as ``ehss_rig.ssp`` (there it is the package's
  ``SystemStructure.ssd``).
* ``plant_rig.ssv`` - ``plant_uncertain.ssv`` with the rig's friction and disturbances,
  servo valve and sensors (``RIG_DISTURBANCE``, ``RIG_VALVE``, ``RIG_SENSORS``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from typing import Any
from xml.sax.saxutils import quoteattr

from ..control.gains import ALGORITHMS, GAINS, rig_gains
from ..experiment import START_TIME, STEP_SIZE, STOP_TIME
from ..model.examples import EXAMPLE_PLANTS
from ..model.params import (
    PAPER_DISTURBANCE,
    RIG_DISTURBANCE,
    RIG_SENSORS,
    RIG_VALVE,
    DisturbanceParams,
    PlantParams,
    SensorParams,
    ValveParams,
    perturb,
)
from .controller_variables import controller_table
from .plant_variables import plant_table
from .variables import Variable

SSD_NAME = "SystemStructure.ssd"
RIG_SSD_NAME = "SystemStructure_rig.ssd"
FMU_TYPE = "application/x-fmu-sharedlibrary"
UNCERTAIN_SEED = 0
UNCERTAINTY = 0.1

NS = (
    'xmlns:ssd="http://ssp-standard.org/SSP1/SystemStructureDescription"\n'
    '  xmlns:ssc="http://ssp-standard.org/SSP1/SystemStructureCommon"\n'
    '  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues"\n'
    '  xmlns:osp="http://opensimulationplatform.com/SSP/OSPAnnotations"'
)


def format_value(value: Any) -> tuple[str, str]:
    """(SSV type, text) of a parameter value; reals with 17 significant digits."""
    if isinstance(value, str):
        return "String", value
    if isinstance(value, int) and not isinstance(value, bool):
        return "Integer", str(value)
    return "Real", repr(float(value))


def ssv(name: str, values: dict[str, Any]) -> str:
    """An SSV 1.0 parameter set with ``values`` (names relative to the component)."""
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<ssv:ParameterSet version="1.0" name={quoteattr(name)}',
        '  xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues">',
        " <ssv:Parameters>",
    ]
    for key, value in values.items():
        kind, text = format_value(value)
        lines.append(
            f"  <ssv:Parameter name={quoteattr(key)}><ssv:{kind} value={quoteattr(text)}/>"
            "</ssv:Parameter>"
        )
    lines += [" </ssv:Parameters>", "</ssv:ParameterSet>", ""]
    return "\n".join(lines)


def _defaults(table: list[Variable]) -> dict[str, Any]:
    return {v.name: v.start for v in table if v.causality == "parameter"}


def parameter_sets() -> dict[str, str]:
    """File name -> SSV text for every committed parameter set."""
    sets = {"plant_nominal.ssv": ssv("plant_nominal", _defaults(plant_table()))}
    uncertain = _defaults(plant_table())
    params = perturb(PlantParams(), UNCERTAINTY, UNCERTAIN_SEED)
    for f in dataclasses.fields(PlantParams):
        uncertain[f.name] = getattr(params, f.name)
    for f in dataclasses.fields(DisturbanceParams):
        uncertain[f.name] = getattr(PAPER_DISTURBANCE, f.name)
    sets["plant_uncertain.ssv"] = ssv("plant_uncertain", uncertain)
    rig = dict(uncertain)
    for cls, values in (
        (DisturbanceParams, RIG_DISTURBANCE),
        (ValveParams, RIG_VALVE),
        (SensorParams, RIG_SENSORS),
    ):
        for f in dataclasses.fields(cls):
            rig[f.name] = getattr(values, f.name)
    sets["plant_rig.ssv"] = ssv("plant_rig", rig)
    for name, (model, sensors) in EXAMPLE_PLANTS.items():
        values = {**_defaults(plant_table()), **model.parameter_values(sensors)}
        sets[f"plant_{name}.ssv"] = ssv(f"plant_{name}", values)
    for algorithm, cls in GAINS.items():  # the five controllers and the experiment (excite)
        values: dict[str, Any] = {"algorithm": algorithm}
        values.update({f"{algorithm}.{k}": v for k, v in dataclasses.asdict(cls()).items()})
        sets[f"controller_{algorithm}.ssv"] = ssv(f"controller_{algorithm}", values)
    for algorithm in ALGORITHMS:
        rig_values: dict[str, Any] = {"algorithm": algorithm, "velocity_source": "estimated"}
        gains = rig_gains(algorithm)
        for f in dataclasses.fields(gains):
            rig_values[f"{algorithm}.{f.name}"] = getattr(gains, f.name)
        name = f"controller_{algorithm}_rig"
        sets[name + ".ssv"] = ssv(name, rig_values)
    return sets


def _connectors(
    table: list[Variable], component: str, fed_only: bool, connections: tuple = ()
) -> list[tuple[str, str]]:
    """(name, kind) of a component's connectors: every output, and its inputs (only those
    a connection feeds if ``fed_only``)."""
    fed = {(end, connector) for _, _, end, connector in connections}
    return [
        (v.name, v.causality)
        for v in table
        if v.causality == "output"
        or (v.causality == "input" and (not fed_only or (component, v.name) in fed))
    ]


def component_element(
    name: str, connectors: Iterable[tuple[str, str]], parameter_set: str | None = None
) -> str:
    """The SSD element of FMU component ``name`` (``resources/<name>.fmu``): its Real
    connectors ``(name, kind)`` and, if given, the ``.ssv`` bound from ``resources/``."""
    rows = "\n".join(
        f'    <ssd:Connector name="{c}" kind="{kind}"><ssc:Real/></ssd:Connector>'
        for c, kind in connectors
    )
    binding = (
        ""
        if parameter_set is None
        else "   <ssd:ParameterBindings>\n"
        f'    <ssd:ParameterBinding source="resources/{parameter_set}"/>\n'
        "   </ssd:ParameterBindings>\n"
    )
    return (
        f'   <ssd:Component name="{name}" type="{FMU_TYPE}" source="resources/{name}.fmu">\n'
        f"   <ssd:Connectors>\n{rows}\n   </ssd:Connectors>\n{binding}   </ssd:Component>"
    )


def ssd_document(name: str, elements: Sequence[str], connections: tuple) -> str:
    """An SSD of the ``elements`` (:func:`component_element`) wired by ``connections``,
    with the default experiment and libcosim's fixed-step annotation (:data:`STEP_SIZE`)."""
    wiring = "\n".join(
        f'  <ssd:Connection startElement="{a}" startConnector="{b}" '
        f'endElement="{c}" endConnector="{d}"/>'
        for a, b, c, d in connections
    )
    body = "\n".join(elements)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<ssd:SystemStructureDescription name="{name}" version="1.0"
  {NS}>
 <ssd:System name="Root">
  <ssd:Elements>
{body}
  </ssd:Elements>
  <ssd:Connections>
{wiring}
  </ssd:Connections>
 </ssd:System>
 <ssd:DefaultExperiment startTime="{START_TIME:g}" stopTime="{STOP_TIME:g}">
  <ssd:Annotations>
   <ssc:Annotation type="com.opensimulationplatform">
    <osp:Algorithm><osp:FixedStepAlgorithm baseStepSize="{STEP_SIZE:g}"/></osp:Algorithm>
   </ssc:Annotation>
  </ssd:Annotations>
 </ssd:DefaultExperiment>
</ssd:SystemStructureDescription>
"""


#: (start component, start connector, end component, end connector).
CONNECTIONS = (
    ("plant", "y", "controller", "y"),
    ("plant", "v", "controller", "v"),
    ("plant", "p_L", "controller", "p_L"),
    ("controller", "u", "plant", "u"),
)
#: The virtual rig's wiring: the controller sees only what the rig's sensors measure
#: (a controller estimating v may ignore its ``v`` input).
RIG_CONNECTIONS = (
    ("plant", "y_m", "controller", "y"),
    ("plant", "v", "controller", "v"),
    ("plant", "p_L_m", "controller", "p_L"),
    ("controller", "u", "plant", "u"),
)


def system_description(
    plant_set: str = "plant_nominal.ssv",
    controller_set: str = "controller_ndo_anc.ssv",
    fed_inputs_only: bool = False,
    connections: tuple = CONNECTIONS,
) -> str:
    """The SSD text (the .ssv sources are bound from ``resources/``).

    Every input and output is a connector; ``fed_inputs_only`` leaves out the inputs no
    connection feeds, for fmpy 0.3.32's ``simulate_ssp``, which wires every unconnected
    input connector to the source of the last connection it saw (docs/design.md).
    ``connections``: :data:`CONNECTIONS` (true outputs) or :data:`RIG_CONNECTIONS`.
    """
    tables = {"controller": controller_table(), "plant": plant_table()}
    sets = {"controller": controller_set, "plant": plant_set}
    elements = [
        component_element(c, _connectors(tables[c], c, fed_inputs_only, connections), sets[c])
        for c in ("controller", "plant")
    ]
    return ssd_document("ehss", elements, connections)


def rig_system_description(fed_inputs_only: bool = False) -> str:
    """The virtual rig's SSD: :data:`RIG_CONNECTIONS`, ``plant_rig.ssv`` on the plant,
    ``controller_ndo_anc_rig.ssv`` (rig gains, estimated velocity) on the controller."""
    return system_description(
        "plant_rig.ssv",
        "controller_ndo_anc_rig.ssv",
        fed_inputs_only=fed_inputs_only,
        connections=RIG_CONNECTIONS,
    )


def sources() -> dict[str, str]:
    """File name -> text of everything in ``ssp/``."""
    out = {SSD_NAME: system_description(), RIG_SSD_NAME: rig_system_description()}
    out.update(parameter_sets())
    return out
