"""``envs.robosync.layout.ObsLayout`` against the observation layout docs/envs.md states: the index table of
the paper's 2-joint arms, the sizes it writes as formulas in ``l`` and ``n``, the blocks of ``n``-joint arms,
the joint (Gymnasium) layout and the agent names; then against the observations the envs give."""

from __future__ import annotations

import re
from pathlib import Path

import gymnasium
import numpy as np
import pytest

from envs import robosync_v0
from envs.robosync.layout import ObsLayout, agent_names

ENVS_MD = (Path(__file__).resolve().parents[1] / "docs" / "envs.md").read_text()


def documented_rows() -> dict[str, str]:
    """The observation table of docs/envs.md: its index column by the first words of its observation column."""
    lines = ENVS_MD.splitlines()
    start = lines.index("| index | observation | unit |")
    rows = {}
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        index, what, _ = (c.strip() for c in line.strip("|").split("|"))
        rows[what.split(" (")[0]] = index
    return rows


def formula(text: str):
    """A size the page writes as ``2 l + 6`` or ``n (l + 3)``, as a function of (l, n)."""
    expr = re.sub(r"(\d|\))\s*(?=[a-z(])", r"\1*", text.strip())  # 2 l -> 2*l, n (l -> n*(l
    expr = re.sub(r"([a-z])\s+(?=\()", r"\1*", expr)
    assert re.fullmatch(r"[\dln*+() ]+", expr), text
    return lambda l, n=2: eval(expr, {}, {"l": l, "n": n})  # noqa: S307 - digits, l, n, + and * only


def span(text: str) -> slice:
    """``0-1`` -> slice(0, 2)."""
    first, last = (int(v) for v in text.split("-"))
    return slice(first, last + 1)


@pytest.mark.parametrize("l", [1, 2, 4, 16])
def test_the_per_agent_blocks_of_2_joint_arms_are_the_documented_indices(l):
    rows = documented_rows()
    layout = ObsLayout(l)
    assert layout.own_q == span(rows["own measured q"])
    assert (layout.y_d, layout.dy_d, layout.ddy_d) == (span(rows["y_d"]), span(rows["dy_d"]), span(rows["ddy_d"]))
    others = rows["measured q of robot"]
    assert others == "8 + 2k, 9 + 2k"  # the row the loop below reads as k -> (8 + 2k, 9 + 2k)
    for k in range(l - 1):  # "robot (i + 1 + k) mod l, k = 0 .. l - 2"
        assert layout.other_q(k + 1) == slice(8 + 2 * k, 9 + 2 * k + 1)
    size = formula(re.search(r"`Box\(-inf, inf, \((.+?),\), float32\)`", ENVS_MD).group(1))
    assert layout.agent_size == size(l)
    assert layout.OTHERS + 2 * (l - 1) == layout.agent_size  # the others' q end the observation


@pytest.mark.parametrize("l", [1, 3, 4])
def test_out_of_range_robots_are_refused(l):
    with pytest.raises(ValueError, match="other robot offset"):
        ObsLayout(l).other_q(l)
    with pytest.raises(ValueError, match="other robot offset"):
        ObsLayout(l).other_q(0)


@pytest.mark.parametrize(("l", "n"), [(4, 2), (4, 3), (8, 3), (2, 4)])
def test_the_blocks_of_n_joint_arms_are_where_the_page_says(l, n):
    """The page: "own q at ``0 .. n-1``, ``y_d``, ``dy_d``, ``ddy_d`` at ``n``, ``2 n``, ``3 n``, the others' q from
    ``4 n``"."""
    stated = re.search(r"per-agent observation is `\((.+?),\)` \(own q at `0 \.\. n-1`, `y_d`, `dy_d`, `ddy_d` at "
                       r"`n`, `2 n`,\s+`3 n`, the others' q from `4 n`\)", ENVS_MD)  # fmt: skip
    assert stated, "docs/envs.md no longer states the n-joint layout as this test reads it"
    layout = ObsLayout(l, n_joints=n)
    assert layout.agent_size == formula(stated.group(1))(l, n)
    assert (layout.own_q, layout.y_d, layout.dy_d, layout.ddy_d) == tuple(slice(b, b + n) for b in (0, n, 2 * n, 3 * n))
    assert layout.reference == slice(n, 4 * n) and layout.OTHERS == 4 * n
    assert [layout.other_q(m) for m in range(1, l)] == [slice(4 * n + n * k, 5 * n + n * k) for k in range(l - 1)]


@pytest.mark.parametrize(("l", "n"), [(4, 2), (3, 3)])
def test_full_state_appends_the_true_velocities_in_robot_order(l, n):
    """The page: "``observe="full_state"`` ... appends the true joint velocities, ``2 l`` entries" (``n l`` for
    ``n`` joints)."""
    assert "appends the true\njoint velocities, `2 l` entries" in ENVS_MD
    plain, full = ObsLayout(l, n_joints=n), ObsLayout(l, full_state=True, n_joints=n)
    assert (
        full.velocities == slice(plain.agent_size, plain.agent_size + n * l)
        and full.agent_size == plain.agent_size + n * l
    )
    assert plain.velocities == slice(plain.agent_size, plain.agent_size)  # empty without full_state


@pytest.mark.parametrize(("l", "n"), [(4, 2), (3, 3)])
def test_the_joint_layout_is_every_q_then_the_reference(l, n):
    """Gymnasium's one agent: "every robot's measured q in robot order, then ``y_d``, ``dy_d``, ``ddy_d``"."""
    assert "every robot's measured q in robot order, then `y_d`,\n`dy_d`, `ddy_d`" in ENVS_MD
    layout = ObsLayout(l, n_joints=n)
    assert layout.joint_q() == slice(0, n * l) and layout.joint_reference() == slice(n * l, n * l + 3 * n)
    assert layout.joint_size == layout.agent_size  # same numbers, another order


def test_agent_names_are_the_documented_ones():
    assert "`robot_0 .. robot_{l-1}`" in ENVS_MD
    assert agent_names(3) == ["robot_0", "robot_1", "robot_2"] and agent_names(1) == ["robot_0"]
    env = robosync_v0.parallel_env("ring16", duration=0.01)
    assert env.possible_agents == agent_names(16)


@pytest.mark.parametrize(("scenario", "l"), [("nominal", 4), ("nominal3", 4), ("ring3link", 8)])
def test_the_envs_observations_sit_where_the_layout_says(scenario, l):
    """What robot i sees of robot i + m is robot i + m's own measurement; every agent sees one reference; the
    joint observation is the per-agent q's in robot order and the same reference; ``read`` returns them."""
    env = robosync_v0.parallel_env(scenario, duration=0.01)
    obs, _ = env.reset(seed=3)
    n = env.scenario.n_joints
    layout = ObsLayout(l, n_joints=n)
    agents = env.possible_agents
    assert all(obs[a].shape == (layout.agent_size,) for a in agents)
    for i, a in enumerate(agents):
        for m in range(1, l):
            np.testing.assert_array_equal(obs[a][layout.other_q(m)], obs[agents[(i + m) % l]][layout.own_q])
        np.testing.assert_array_equal(obs[a][layout.reference], obs[agents[0]][layout.reference])
    y, ref = layout.read(obs, agents)
    np.testing.assert_array_equal(y, np.stack([obs[a][layout.own_q] for a in agents]))
    assert ref.shape == (3, n)
    joint = gymnasium.make("envs:RoboSync-v0", scenario=scenario, duration=0.01)
    o, _ = joint.reset(seed=3)
    q, joint_ref = layout.read_joint(o)
    np.testing.assert_array_equal(q, y)
    np.testing.assert_array_equal(joint_ref, ref)
