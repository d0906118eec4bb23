"""The kinds of arm model behind one door: the paper's 2-link ``ArmParams`` (suite v0's closed-form
kernel, ``envs.robosync.dynamics``, kept for its bits), the same kernel's ``LumpedArm`` (a 2-link arm by its
lumped constants, as identification gives them) and the n-link ``ChainParams`` (the generic kernel,
``envs.robosync.chain``).

Whatever depends on which kind a robot or a nominal model is asks here: the true plants of the world,
the parameter changes a scenario may apply, and the nominal model of the controllers (the reference
controller's compiled kernels and the classical baselines' inverse dynamics). A third kind of arm is a
change to this module and the kernels, nowhere else.

>>> from envs.robosync.chain import ChainParams
>>> table, chain = kernel_tables([ArmParams()] * 3)
>>> table.shape, chain
((3, 16), False)
>>> table, chain = kernel_tables([ChainParams.preset("arm3")])
>>> table.shape, chain
((1, 3, 12), True)
"""

from __future__ import annotations

import dataclasses

import numpy as np

from envs.robosync.chain import ChainParams
from envs.robosync.dynamics import LUMPED_FIELDS, N_PARAMS, ArmParams, LumpedArm

ARM_TYPES = (ArmParams, LumpedArm, ChainParams)
"""what a robot is: the paper's 2-link ``ArmParams`` or ``LumpedArm`` (suite v0's kernel) or an n-link
``ChainParams``"""
ARM_FIELDS = tuple(f.name for f in dataclasses.fields(ArmParams) if f.type in ("float", float))
"""the scalar fields of a 2-link ``ArmParams``; an n-link ``ChainParams`` names the same per link (``m3``, ``lc3``)"""


def is_chain(arm) -> bool:
    """Whether ``arm`` steps with the generic n-link kernel (a ``ChainParams``) rather than suite v0's
    2-link one (an ``ArmParams``)."""
    if isinstance(arm, ChainParams):
        return True
    if isinstance(arm, (ArmParams, LumpedArm)):
        return False
    raise TypeError(f"an arm is an ArmParams, a LumpedArm or a ChainParams, got {arm!r}")


def kernel_tables(arms) -> tuple[np.ndarray, bool]:
    """``(table, chain)`` of a sequence of arms of one kind, as the compiled kernels read them: the
    paper's arms as their parameter rows ``(R, N_PARAMS)`` (``chain`` False), n-link arms as their link tables
    ``(R, n, LINK_COLS)`` (``chain`` True)."""
    arms = list(arms)
    chain = is_chain(arms[0])
    if any(is_chain(a) != chain for a in arms):
        raise TypeError(f"arms of one table must be of one kind, got {sorted({type(a).__name__ for a in arms})}")
    return np.stack([a.table() if chain else a.row() for a in arms]), chain


def link_table(arm) -> np.ndarray:
    """The link table ``(n, LINK_COLS)`` of either kind of arm: an n-link chain's own, or the paper's 2-link
    arm as the equal 2-link chain (``ChainParams.from_arm``), for engines with one generic kernel (JAX). A
    ``LumpedArm`` has no mass distribution to build a chain from: ValueError."""
    if isinstance(arm, LumpedArm):
        raise ValueError(
            "a LumpedArm steps only with the 2-link kernel (the numba engine); the link table of an "
            "n-link engine needs a mass distribution (ArmParams or ChainParams)"
        )
    return (arm if is_chain(arm) else ChainParams.from_arm(arm)).table()


def parameter_names(arm) -> tuple[str, ...]:
    """The parameters a ``ParameterChange`` may scale on ``arm``: ``m1, m2, l1, ...``, ``g`` (``a1 .. b2`` of a
    ``LumpedArm``)."""
    if isinstance(arm, LumpedArm):
        return LUMPED_FIELDS
    return arm.scalar_fields() if is_chain(arm) else ARM_FIELDS


def nominal_arrays(nominal) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(P_nominal, links_nominal, chain)`` of a nominal model, as the compiled controllers take it: the
    paper's 2-link arm as its parameter row ``(N_PARAMS,)``, closed form (``chain`` False), or an n-link chain as
    its link table ``(n, LINK_COLS)`` (``chain`` True); the other array is a placeholder."""
    (table,), chain = kernel_tables([nominal])
    return (np.zeros(N_PARAMS), table, True) if chain else (table, np.zeros((1, 1)), False)


def nominal_tables(nominal, n_robots: int) -> tuple[np.ndarray, bool]:
    """``(params, chain)``: the nominal model once per robot, as the array forms of the models take it:
    parameter columns ``(N_PARAMS, l)`` of the paper's arm, or link tables ``(l, n, LINK_COLS)`` of a chain."""
    table, chain = kernel_tables([nominal] * n_robots)
    return (table if chain else table.T), chain
