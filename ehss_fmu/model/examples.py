"""Two example actuators unlike the paper's (20 kg on 6.4 cm2 at 21 MPa; on the rig a
64 Hz valve), for trying ``ehss excite -> identify -> tune --plant -> compare --plant`` end
to end (docs/own-actuator.md). ``ssp/plant_<name>.ssv`` are generated from them.

- ``large_cylinder``: 150 kg on 20 cm2 at 14 MPa, 1.2 l of oil, no spring, an 80 Hz servo
  valve; about 0.6 m/s unloaded at full command.
- ``small_fast``: 3 kg on 2 cm2 at 21 MPa, 20 cm3 of oil, no spring, a 250 Hz servo valve;
  about 1 m/s unloaded.
"""

from __future__ import annotations

import math

from .params import DisturbanceParams, PlantParams, SensorParams, ValveParams
from .plant import PlantModel

#: Name -> (plant, sensors).
EXAMPLE_PLANTS: dict[str, tuple[PlantModel, SensorParams]] = {
    "large_cylinder": (
        PlantModel(
            PlantParams(
                m=150.0, A=2e-3, B=2000.0, K=0.0, V_t=1.2e-3, C_t=5e-12, k_v=5e-5, p_s=14e6
            ),
            DisturbanceParams(F_c=200.0, F_d0=300.0),
            valve=ValveParams(valve_omega=2 * math.pi * 80.0, valve_zeta=0.7),
        ),
        SensorParams(noise_y=2e-6, noise_p=25e3, resolution_y=5e-6, resolution_p=5e3),
    ),
    "small_fast": (
        PlantModel(
            PlantParams(m=3.0, A=2e-4, B=50.0, K=0.0, V_t=2e-5, C_t=5e-13, k_v=7e-6),
            DisturbanceParams(F_c=10.0, F_d0=5.0),
            valve=ValveParams(valve_omega=2 * math.pi * 250.0, valve_zeta=0.7),
        ),
        SensorParams(noise_y=1e-6, noise_p=20e3, resolution_y=1e-6, resolution_p=5e3),
    ),
}
