"""The structural floors of the paper's law (docs/controller.md, "Structural floors").

The DRS-BLF is proportional in every subsystem (K_j = epsilon_j / 2 with the barrier terms
negligible), so two errors remain whatever the gains:

* voltage interface, at constant speed v: its current loop is proportional, so the q
  current error carries the back-EMF, e_3 = -u_q / K3 ~ -k_e v / K3, and the position
  error follows e1 = -k_tau k_e v / (K1 K2 K3) (plus the load's share below);
* either interface, under a constant load torque tau_L at standstill: the static offset
  e1 = -tau_L / (K1 K2) of a law without integral action.

Each is held here against one run of the direct loop with the gains of that run, the
barrier made negligible (zeta_j = 1e-9) so that the law is its proportional part.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.engine.direct_loop import run_direct
from emla_controller_fmu import DrsBlfController, DrsBlfParameters, QuinticTrajectory
from emla_controller_fmu.planner import parse_waypoints
from emla_spec.registry import TORQUE, VOLTAGE
from plant_model import EmlaParameters, EmlaPlant
from plant_model.load import LoadProfile

#: a constant-speed stretch: 0.02 m/s from 2 s to 8 s (a quintic with matching end
#: velocities and the displacement v T is a straight line)
V = 0.02
RAMP = f"0:0.05:0; 2:0.07:{V}; 8:0.19:{V}; 10:0.21:0"
#: proportional-only DRS-BLF: the barrier's share 1e-9 of the loop gain
P_ONLY = dict(zeta_1=1e-9, zeta_2=1e-9, zeta_3=1e-9, zeta_4=1e-9)


def _gains(params):
    return [getattr(params, f"epsilon_{j}") / 2.0 for j in (1, 2, 3)]


def test_voltage_interface_back_emf_floor():
    """e1 = -k_tau k_e v / (K1 K2 K3) - tau_m (1 + R_s / K3) / (K1 K2) over the
    constant-speed stretch (tau_m: the torque the motion needs, friction and losses)."""
    plant_p = EmlaParameters().ideal()
    ctrl_p = DrsBlfParameters(**P_ONLY)
    K1, K2, K3 = _gains(ctrl_p)
    traj = QuinticTrajectory(parse_waypoints(RAMP))
    plant = EmlaPlant(plant_p, x0=0.05)
    r = run_direct(traj, DrsBlfController(ctrl_p), plant, LoadProfile("0:0"), 8.0)
    w = (r["t"] > 6.0) & (r["t"] < 8.0)
    assert np.allclose(r["v_ref"][w], V, rtol=1e-9)
    k_e = plant_p.p * plant_p.psi_pm * plant_p.c_RL
    back_emf = ctrl_p.k_tau * k_e * V / (K1 * K2 * K3)
    load_share = float(np.mean(r["tau_m"][w])) * (1.0 + plant_p.R_s / K3) / (K1 * K2)
    e1 = float(np.mean((r["x"] - r["x_ref"])[w]))
    # the floor is millimetres with the default gains: the back-EMF term is most of it
    assert back_emf > 1e-3
    assert e1 == pytest.approx(-(back_emf + load_share), rel=0.01)
    # and no gain of the same structure removes it: doubling K3 halves the back-EMF term
    ctrl_2 = DrsBlfParameters(**P_ONLY, epsilon_3=2.0 * ctrl_p.epsilon_3)
    r2 = run_direct(
        QuinticTrajectory(parse_waypoints(RAMP)),
        DrsBlfController(ctrl_2),
        EmlaPlant(plant_p, x0=0.05),
        LoadProfile("0:0"),
        8.0,
    )
    e1_2 = float(np.mean((r2["x"] - r2["x_ref"])[w]))
    load_2 = float(np.mean(r2["tau_m"][w])) * (1.0 + plant_p.R_s / (2.0 * K3)) / (K1 * K2)
    assert e1_2 == pytest.approx(-(back_emf / 2.0 + load_2), rel=0.01)


@pytest.mark.parametrize("interface", [VOLTAGE, TORQUE], ids=str)
def test_static_offset_under_constant_load(interface):
    """At rest under a constant load F_L: e1 = -tau_L / (K1 K2), tau_L = F_L / c_RL (the
    ideal plant without Coulomb friction and mesh loss: nothing but the motor holds the
    load, and the rod comes to rest within the run).  In the voltage
    interface the proportional current loop adds its own share: holding i_q = tau_L / k_tau
    needs u_q = R_s i_q, which its error e_3 = -u_q / K3 carries, so
    e1 = -tau_L (1 + R_s / K3) / (K1 K2)."""
    F = 25000.0
    plant_p = (
        EmlaParameters().ideal().with_(eta_drive=1.0, eta_back=1.0, F_coulomb=0.0, F_static=0.0)
    )
    plant_p = plant_p.with_(**dict(interface.plant))
    ctrl_p = DrsBlfParameters(**P_ONLY, current_loop=not interface.drive)
    K1, K2, K3 = _gains(ctrl_p)
    traj = QuinticTrajectory(parse_waypoints("0:0.1; 1:0.1"))
    plant = EmlaPlant(plant_p, x0=0.1, F_L0=F)
    r = run_direct(traj, DrsBlfController(ctrl_p), plant, LoadProfile(f"0:{F}"), 6.0)
    tau_L = F / plant_p.c_RL
    current_share = 0.0 if interface.drive else plant_p.R_s / K3
    e1 = float(np.mean((r["x"] - r["x_ref"])[r["t"] > 5.0]))
    assert e1 == pytest.approx(-tau_L * (1.0 + current_share) / (K1 * K2), rel=0.005)
    assert float(np.mean(r["tau_m"][r["t"] > 5.0])) == pytest.approx(tau_L, rel=0.01)
