"""An FMI 3.0 FMU from another tool (pythonfmu3), swapped in through a plant spec alone."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plant_models import FmuPlant, load_spec
from reference_models import siso_rhs

DATA = Path(__file__).resolve().parent / "data"
SPEC = Path(__file__).resolve().parent.parent / "plant_models" / "siso_cstr" / "plant.toml"


@pytest.fixture(scope="module")
def fmi3_plant(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fmi3")
    subprocess.run([sys.executable, "-m", "pythonfmu3", "build", "-f", str(DATA / "siso_cstr_fmi3.py"), "-d",
                    str(folder)], check=True, capture_output=True, timeout=300)
    spec_file = folder / "plant.toml"
    spec_file.write_text(SPEC.read_text().replace('fmu = "siso_cstr"', 'fmu = "SisoCstr3.fmu"'))
    return load_spec(spec_file)


def test_fmi3_co_simulation_fmu_matches_the_reference(fmi3_plant):
    start, target = fmi3_plant.product("B"), fmi3_plant.product("E")
    with FmuPlant(fmi3_plant.fmu_file(), fmi3_plant, x0=start.x, u0=start.u) as plant:
        assert plant.fmi_version == "3.0" and plant.uses_co_simulation
        x = [plant.step(target.u, 0.02)[0] for _ in range(25)]
        f = plant.derivatives(start.x, target.u)  # probed: FMI 3.0 ME is not used
    from scipy.integrate import solve_ivp

    t = 0.02 * np.arange(1, 26)
    reference = solve_ivp(lambda _, y: siso_rhs(y, target.u), (0, t[-1]), start.x, method="Radau", rtol=1e-11,
                          atol=1e-13, t_eval=t).y[0]
    np.testing.assert_allclose(x, reference, rtol=1e-6)
    np.testing.assert_allclose(f, siso_rhs(start.x, target.u), rtol=1e-4)


@pytest.mark.hostile
def test_fmi3_non_finite_input_is_refused(fmi3_plant):
    with FmuPlant(fmi3_plant.fmu_file(), fmi3_plant) as plant:
        with pytest.raises(Exception, match="input 'Q' = nan is not finite"):
            plant.step([np.nan], 0.02)


@pytest.mark.hostile
def test_minlp_refuses_a_co_simulation_only_fmu_by_name(fmi3_plant):
    from plant_models.casadi_dynamics import casadi_dynamics
    from plant_models.errors import FmuError

    with pytest.raises(FmuError, match="needs f\\(x, u\\) from a Model Exchange FMU"):
        casadi_dynamics(fmi3_plant)


@pytest.mark.hostile
def test_non_finite_states_with_an_ok_status_stop_the_plant(tmp_path):
    """A hostile variant (built here): NaN states once d_C_R is set, with the FMU reporting success."""
    from plant_models import PlantStepError

    # its own class and module names: pythonfmu3 FMUs import their module by name, once per process
    source = (DATA / "siso_cstr_fmi3.py").read_text().replace("SisoCstr3", "HostileCstr3").replace(
        "        return True",
        "        if self.d_C_R != 0.0:\n            self.C_R = float('nan')\n        return True")
    (tmp_path / "hostile_cstr_fmi3.py").write_text(source)
    subprocess.run([sys.executable, "-m", "pythonfmu3", "build", "-f", str(tmp_path / "hostile_cstr_fmi3.py"), "-d",
                    str(tmp_path)], check=True, capture_output=True, timeout=300)
    (tmp_path / "plant.toml").write_text(SPEC.read_text().replace('fmu = "siso_cstr"', 'fmu = "HostileCstr3.fmu"'))
    spec = load_spec(tmp_path / "plant.toml")
    product = spec.product("B")
    with FmuPlant(spec.fmu_file(), spec, x0=product.x, u0=product.u) as plant:
        plant.step(product.u, 0.02)  # fine while undisturbed
        plant.set_disturbances([1.0])
        with pytest.raises(PlantStepError, match=r"state C_R is not finite \(nan\) at t = 0.04 although the FMU "
                                                 r"reported success"):
            plant.step(product.u, 0.02)
