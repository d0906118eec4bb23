"""Real arms by name: published identified parameters of hardware, as ``LumpedArm`` s the plant steps.

``realaigym_A0`` and ``realaigym_C0`` are RealAIGym's open double pendulum (repository
``dfki-ric-underactuated-lab/double_pendulum``, BSD 3-Clause; F. Wiebe et al., "Open Source
Dual-Purpose Acrobot and Pendubot Platform: Benchmarking Control Algorithms for Underactuated
Robotics", IEEE Robotics & Automation Magazine 31(2), 2024): two quasi-direct-drive motors with 6:1
gears, parameters of its designs A.0 (``identified_parameters/design_A.0/model_2.0``) and C.0
(``design_C.0/model_3.0``), copied as numbers. Their model is eq. (1) with inertias about the joints
``I1``, ``I2`` (link 2's below ``m2 r2^2`` on design C.0: no mass distribution with a positive inertia
about the centre has it, a ``LumpedArm`` does), one rotor inertia ``Ir`` for both motors, gear ratio
``gr`` and ``-gr Ir`` in M12 (motor 2's rotor turns against joint 2: ``gr = (6, -6)`` here), and the
friction ``b dq + cf arctan(100 dq)``, written here as eq. (2)'s ``Bf1 tanh(w1 dq)`` with the same
level at speed (``Bf1 = cf pi / 2``) and the same slope at rest (``w1 = 200 / pi``).

>>> arm = preset("realaigym_C0")
>>> round(arm.a3 - arm.a4, 6)        # motor 2's rotor: gr^2 Ir + gr Ir, M12's constant apart from M22's
0.004174
"""

from __future__ import annotations

import math

from envs.robosync.dynamics import LumpedArm

ARCTAN_SHARPNESS = 100.0
"""the owners' friction: ``cf arctan(100 dq)``"""

OWNERS = {
    # mass m [kg], length l [m], centre of mass r [m], inertia about the joint I [kg m^2] per link;
    # rotor inertia Ir [kg m^2], gear ratio gr, viscous b [N m s/rad], Coulomb cf [N m] per joint
    "realaigym_A0": dict(m=(0.5593806151425046, 0.6043459469186889), l=(0.3, 0.2), r=(0.3, 0.18377686083653508),
                         I=(0.053470810264216295, 0.02392374528789766), Ir=7.659297952841183e-05, gr=6.0,
                         b=(0.001, 0.001), cf=(0.093, 0.078), g=9.81),
    "realaigym_C0": dict(m=(0.6416937799349799, 0.563935954099688), l=(0.2, 0.3), r=(0.2, 0.3212669909674605),
                         I=(0.02671076499939512, 0.053878129629650884), Ir=9.937281205437459e-05, gr=6.0,
                         b=(0.001, 0.001), cf=(0.093, 0.078), g=9.81),
}  # fmt: skip
"""the owners' identified parameters, in their own form"""


def from_owners(p: dict, rotor: bool = True) -> LumpedArm:
    """The ``LumpedArm`` of a parameter set in the owners' form (:data:`OWNERS`); ``rotor=False`` drops the
    motors (what the plant could hold before it had them)."""
    Ir = p["Ir"] if rotor else 0.0
    return LumpedArm.from_joint_axis(
        m=p["m"], l=p["l"], r=p["r"], J=p["I"], Ir=Ir, gr=(p["gr"], -p["gr"]), g=p["g"], Bv=p["b"],
        Bf1=tuple(c * math.pi / 2 for c in p["cf"]), w1=2 * ARCTAN_SHARPNESS / math.pi, Bf2=0.0, w2=1.0,
    )  # fmt: skip


def preset(name: str) -> LumpedArm:
    """A real arm by name (:data:`OWNERS`)."""
    if name not in OWNERS:
        raise ValueError(f"unknown hardware preset {name!r}; valid: {', '.join(OWNERS)}")
    return from_owners(OWNERS[name])
