"""The five experts behave as section 5 of the paper says, as explicit stochastic policies."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from lfo_msgs_py.contract import DOWN, LEFT, N_ACTIONS, RIGHT, STAND, UP
from lfo_sim.episode import run_episode
from lfo_sim.experts import registry
from lfo_sim.experts.base import Expert, sample
from lfo_sim.experts.explorer import SmartExplorer
from lfo_sim.experts.fixed_sequence import fixed_sequence
from lfo_sim.maps import load_map, parse_map
from lfo_sim.world import MapView, World

OPEN_4x3 = "######\n#V...#\n#....#\n#....#\n######\n"
NAMES = ["rnd", "str", "zz", "seq", "exp"]


def spec_of(text: str):
    return parse_map(text, "t")


def obs_after(text: str, actions=()):
    w = World(spec_of(text))
    for a in actions:
        w.step(a)
    return w.observation()


def trajectory(rec) -> list[tuple[int, int]]:
    return [tuple(p) for p in rec.positions] + [rec.final_position]


@pytest.fixture
def clean_registry(monkeypatch):
    saved = dict(registry.EXPERTS)
    monkeypatch.delenv(registry.ENV_VAR, raising=False)
    yield
    registry.EXPERTS.clear()
    registry.EXPERTS.update(saved)
    registry._loaded_env = None
    registry._loaded_entry_points = False


# --- generic properties ------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("map_name", ["8x8-4", "32x32"])
def test_distributions_are_valid_and_side_effect_free(name, map_name):
    spec = load_map(map_name)
    e = registry.make_expert(name, seed=5)
    e.reset(spec)
    w = World(spec)
    for _ in range(300):
        obs = w.observation()
        before = e.state()
        p1 = e.distribution(obs)
        p2 = e.distribution(obs)
        assert e.state() == before  # distribution() has no side effect
        assert p1.shape == (N_ACTIONS,) and np.array_equal(p1, p2)
        assert (p1 >= 0).all() and abs(p1.sum() - 1.0) < 1e-12
        a, p = e.act(obs)
        assert np.array_equal(p, p1) and p[a] > 0
        w.step(a)


@pytest.mark.parametrize("name", NAMES)
def test_update_accepts_actions_the_expert_did_not_choose(name):
    spec = load_map("32x32-2")
    e = registry.make_expert(name, seed=1)
    e.reset(spec)
    w = World(spec)
    twin = registry.make_expert(name, seed=1)  # fed the very same steps: its state must follow identically
    twin.reset(spec)
    rng = np.random.default_rng(9)
    states = set()
    for _ in range(400):
        obs = w.observation()
        p = e.distribution(obs)
        assert abs(p.sum() - 1) < 1e-12
        a = int(rng.integers(5))  # a learner in control
        e.update(obs, a)
        twin.update(obs, a)
        w.step(a)
        state = e.state()
        assert state == twin.state()
        states.add(json.dumps(state, sort_keys=True))  # JSON-able, as /lfo/expert/state publishes it
    if name in ("zz", "seq", "exp"):  # experts with memory: the executed actions move their state
        assert len(states) > 1


def test_sample_follows_the_distribution():
    p = np.array([0.1, 0.2, 0.3, 0.4, 0.0])
    rng = np.random.default_rng(0)
    draws = np.bincount([sample(p, rng) for _ in range(20000)], minlength=5) / 20000
    assert np.allclose(draws, p, atol=0.015) and draws[4] == 0


def test_act_samples_rnd_uniformly_without_dirt():
    e = registry.make_expert("rnd", seed=3)
    spec = spec_of(OPEN_4x3)
    e.reset(spec)
    obs = World(spec).observation()
    freq = np.bincount([e.act(obs)[0] for _ in range(10000)], minlength=5) / 10000
    assert np.allclose(freq, 0.2, atol=0.02)


def test_seeds_and_episode_index():
    spec = load_map("8x8")
    a = run_episode(spec, registry.make_expert("rnd", seed=1), 300).actions
    b = run_episode(spec, registry.make_expert("rnd", seed=1), 300).actions
    c = run_episode(spec, registry.make_expert("rnd", seed=2), 300).actions
    d = run_episode(spec, registry.make_expert("rnd", seed=1), 300, episode_index=1).actions
    assert np.array_equal(a, b) and not np.array_equal(a, c) and not np.array_equal(a, d)
    e = registry.make_expert("exp", seed=4)
    assert np.array_equal(run_episode(spec, e, 200).actions, run_episode(spec, e, 200).actions)  # reset reseeds


# --- dirt seeking (RND, STR, EXP) --------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["rnd", "str", "exp"])
def test_dirt_seekers_go_straight_for_visible_dirt(name):
    e = registry.make_expert(name)
    text = "########\n#......#\n#V...*.#\n#......#\n########\n"  # dirt 4 cells to the right
    e.reset(spec_of(text))
    rec = run_episode(spec_of(text), e, 4)
    assert rec.actions.tolist() == [RIGHT] * 4 and rec.summary.dirt_cleaned == 1
    assert all(p[RIGHT] == 1.0 for p in rec.probs)
    # nearest wins; equally near ones are tied uniformly
    near = "#######\n#..*..#\n#.....#\n#.*V..#\n#######\n"  # left at 1, up at 2
    e.reset(spec_of(near))
    assert e.distribution(obs_after(near))[LEFT] == 1.0
    tie2 = "#######\n#..*..#\n#.....#\n#*.V.*#\n#######\n"  # up 2, left 2, right 2
    e.reset(spec_of(tie2))
    p = e.distribution(obs_after(tie2))
    assert np.allclose(p[[UP, LEFT, RIGHT]], 1 / 3) and p[DOWN] == p[STAND] == 0


def test_zigzag_ignores_dirt():
    text = "#######\n#..*..#\n#.....#\n#V....#\n#######\n"
    e = registry.make_expert("zz")
    e.reset(spec_of(text))
    p = e.distribution(obs_after(text, [RIGHT, RIGHT]))  # dirt straight above
    assert p[RIGHT] == 1.0


# --- STR ---------------------------------------------------------------------------------------------------
def test_straight_line_goes_straight_until_collision_then_repicks():
    spec = spec_of("#########\n#.......#\n#...#...#\n#V......#\n#.......#\n#########\n")
    rec = run_episode(spec, registry.make_expert("str", seed=2), 400)
    w = World(spec)
    picks = 0
    for t in range(len(rec)):
        w._pos = tuple(rec.positions[t])
        p = w.perceive()
        a = int(rec.actions[t])
        assert a != STAND and not p.blocked(a)  # never bumps (open map, a free move always exists)
        if t > 0 and not p.blocked(int(rec.actions[t - 1])):
            assert a == rec.actions[t - 1] and rec.probs[t][a] == 1.0  # straight on
        elif t > 0:
            picks += 1
            free = [m for m in (UP, DOWN, LEFT, RIGHT) if not p.blocked(m)]
            assert np.allclose(rec.probs[t][free], 1 / len(free))
        assert rec.states[t + 1 if t + 1 < len(rec) else t]["direction"] is not None
    assert picks > 10 and rec.moved.all()
    assert rec.states[0] == {"direction": None}


# --- ZZ ----------------------------------------------------------------------------------------------------
def test_zigzag_boustrophedon_in_open_room_turns_at_bottom_and_top():
    spec = spec_of(OPEN_4x3)  # 4 wide, 3 high, start top-left (0, 2)
    rec = run_episode(spec, registry.make_expert("zz"), 36)
    R, L, D, U = RIGHT, LEFT, DOWN, UP
    sweep = [R, R, R, D, L, L, L, D, R, R, R,  # down to the bottom row
             U, L, L, L, U, R, R, R,           # bottom reached: back up
             D, L, L, L, D, R, R, R]           # top reached: down again
    assert rec.actions.tolist()[: len(sweep)] == sweep
    assert rec.moved.all() and (rec.probs.max(axis=1) == 1.0).all()
    assert rec.summary.cells_covered == 12
    rows = [y for _, y in trajectory(rec)]
    assert rows[:12] == [2, 2, 2, 2, 1, 1, 1, 1, 0, 0, 0, 0]


def test_zigzag_two_by_two_sweeps_each_band_once_and_start_left():
    spec = spec_of("########\n#VV....#\n#VV....#\n#......#\n#......#\n#......#\n#......#\n########\n")
    rec = run_episode(spec, registry.make_expert("zz"), 30)
    R, L, D, U = RIGHT, LEFT, DOWN, UP
    assert rec.actions.tolist()[:22] == [R] * 4 + [D, D] + [L] * 4 + [D, D] + [R] * 4 + [U, U] + [L] * 4
    assert rec.summary.cells_covered == 36
    corridor = spec_of("######\n#...V#\n#....#\n######\n")
    left = run_episode(corridor, registry.make_expert("zz", start_direction="left"), 8)
    assert left.actions.tolist()[:5] == [L, L, L, D, R]


def test_zigzag_parameters_checked():
    with pytest.raises(ValueError, match="start_direction"):
        registry.make_expert("zz", start_direction="diagonal")


# --- SEQ ---------------------------------------------------------------------------------------------------
def test_fixed_sequence_is_pinned_and_seed_independent():
    assert fixed_sequence(15) == (2, 2, 3, 0, 0, 4, 4, 4, 2, 2, 1, 4, 0, 2, 3)
    assert len(fixed_sequence(20)) == 20
    a = run_episode(load_map("8x8"), registry.make_expert("seq", seed=1), 60).actions
    b = run_episode(load_map("32x32"), registry.make_expert("seq", seed=99), 60).actions
    assert np.array_equal(a, b)


@pytest.mark.parametrize("length", [15, 20, 7])
def test_seq_period_is_exactly_the_sequence_length(length):
    rec = run_episode(load_map("8x8-3"), registry.make_expert("seq", sequence_length=length), 6 * length)
    acts = rec.actions.tolist()
    assert all(acts[t] == acts[t + length] for t in range(len(acts) - length))
    for d in range(1, length):
        assert any(acts[t] != acts[t + d] for t in range(len(acts) - d)), f"period {d} < {length}"
    assert [s["index"] for s in rec.states] == [t % length for t in range(len(acts))]
    assert (rec.probs.max(axis=1) == 1.0).all()


def test_seq_explicit_sequence_and_errors():
    e = registry.make_expert("SEQ", sequence=["up", "right", 1])
    assert e.sequence == (UP, RIGHT, DOWN) and e.params["sequence_length"] == 3
    with pytest.raises(ValueError, match="unknown action"):
        registry.make_expert("seq", sequence=["jump"])
    with pytest.raises(ValueError, match="sequence_length"):
        registry.make_expert("seq", sequence=[0, 1], sequence_length=5)


# --- EXP ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "text",
    [
        OPEN_4x3,
        # a closed room (right) that can never be reached: EXP must still stop
        "#########\n#V...#..#\n#.#..#..#\n#....#..#\n#########\n",
        # 2x2 vacuum, obstacles
        "#########\n#VV.....#\n#VV.##..#\n#.......#\n#...#...#\n#########\n",
    ],
)
def test_explorer_stops_exactly_when_all_reachable_positions_are_visited(text):
    spec = spec_of(text)
    reachable = MapView.of(spec).reachable_positions
    rec = run_episode(spec, registry.make_expert("exp", seed=3), 600)
    traj = trajectory(rec)
    stopped = [s["stopped"] for s in rec.states]
    assert True in stopped, "never stopped"
    t_stop = stopped.index(True)
    assert set(traj[: t_stop + 1]) == reachable  # everything visited by then ...
    assert set(traj[:t_stop]) != reachable  # ... and only just then
    assert all(stopped[t_stop:])
    assert (rec.actions[t_stop:] == STAND).all() and (rec.probs[t_stop:, STAND] == 1.0).all()
    for t in range(t_stop):  # before: exploring with 0.75 on the path step (no dirt on these maps)
        assert not rec.states[t]["stopped"]
        assert sorted(rec.probs[t].tolist()) == [0.0625] * 4 + [0.75]


def test_explorer_state_is_exact_and_compact():
    spec = load_map("32x32")
    view = MapView.of(spec)
    e = SmartExplorer(seed=0)
    rec = run_episode(spec, e, 300)
    st = e.state()
    bits = int(st["visited_bits"], 16)
    visited = {p for i, p in enumerate(view.position_list) if bits >> i & 1}
    assert visited == set(trajectory(rec)) and st["visited"] == len(visited)
    assert st["reachable"] == len(view.reachable_positions)
    assert st["target"] is not None and tuple(st["target"]) not in visited
    assert len(str(st)) < 400


def test_explorer_p_explore_parameter():
    e = registry.make_expert("exp", p_explore=1.0)
    rec = run_episode(spec_of(OPEN_4x3), e, 30)
    assert (rec.probs.max(axis=1) == 1.0).all()
    with pytest.raises(ValueError, match="p_explore"):
        registry.make_expert("exp", p_explore=1.5)


# --- registry ----------------------------------------------------------------------------------------------
def test_registry_names_case_insensitive_and_errors(clean_registry):
    assert registry.expert_names()[:5] == ["RND", "STR", "ZZ", "SEQ", "EXP"]
    for n in NAMES + ["Rnd", " EXP "]:
        assert isinstance(registry.make_expert(n), Expert)
    with pytest.raises(ValueError) as ei:
        registry.make_expert("foo")
    assert all(n in str(ei.value) for n in NAMES)
    with pytest.raises(ValueError, match=r"no parameter\(s\) speed.*start_direction='right'"):
        registry.make_expert("zz", speed=3)
    with pytest.raises(ValueError, match="none"):
        registry.make_expert("rnd", x=1)


class _Lazy(Expert):
    name = "LAZY"
    PARAMS = {"patience": 3}

    def _reset(self, spec):
        self.n = 0

    def distribution(self, obs):
        return np.eye(N_ACTIONS)[STAND]

    def update(self, obs, action):
        self.n += 1

    def state(self):
        return {"n": self.n}


def test_register_expert(clean_registry):
    registry.register_expert("lazy", _Lazy)
    e = registry.make_expert("LaZy", patience=5)
    assert e.params == {"patience": 5}
    assert (run_episode(load_map("8x8"), e, 5).actions == STAND).all()
    with pytest.raises(ValueError, match="already registered"):
        registry.register_expert("rnd", _Lazy)
    with pytest.raises(TypeError):
        registry.register_expert("x", dict)  # type: ignore[arg-type]


PLUGIN = '''
import numpy as np
from lfo_sim.experts.base import ONE_HOT, Expert

class Dancer(Expert):
    name = "DANCE"
    def _reset(self, spec):
        self.k = 0
    def distribution(self, obs):
        return ONE_HOT[self.k % 2]
    def update(self, obs, action):
        self.k += 1
    def state(self):
        return {"k": self.k}
'''


def test_plugins_from_env_var_and_entry_points(clean_registry, tmp_path, monkeypatch):
    (tmp_path / "lfo_test_plugin_mod.py").write_text(PLUGIN)
    dist = tmp_path / "lfo_test_plugin-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: lfo-test-plugin\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[lfo_sim.experts]\nDANCE2 = lfo_test_plugin_mod:Dancer\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    registry.load_plugins(refresh=True)
    assert registry.expert_class("dance") is not None  # entry point (named by the class's own name)
    registry.EXPERTS.pop("DANCE")
    monkeypatch.setenv("LFO_EXPERTS", "lfo_test_plugin_mod:Dancer")
    assert "DANCE" in registry.expert_names()
    rec = run_episode(load_map("8x8"), registry.make_expert("dance"), 6)
    assert rec.actions.tolist() == [0, 1, 0, 1, 0, 1]
    monkeypatch.setenv("LFO_EXPERTS", "no_such_module_xyz:Thing")
    with pytest.raises(ValueError, match="cannot import"):
        registry.expert_names()
    monkeypatch.setenv("LFO_EXPERTS", "justamodule")
    with pytest.raises(ValueError, match="module:Class"):
        registry.expert_names()


def test_expert_copy_is_independent():
    """A deep copy continues exactly like the original (same state and random stream), and apart from it."""
    spec = load_map("8x8")
    e = registry.make_expert("rnd", seed=7)  # stochastic at every step: a shared or reset rng would show
    e.reset(spec)
    w = World(spec)
    for _ in range(20):
        w.step(e.act(w.observation())[0])
    f = copy.deepcopy(e)
    wf = copy.deepcopy(w)
    frozen = (f.state(), f.rng.bit_generator.state)
    ours = []
    for _ in range(200):
        a, _p = e.act(w.observation())
        w.step(a)
        ours.append(a)
    assert (f.state(), f.rng.bit_generator.state) == frozen  # the original's steps did not touch the copy
    theirs = []
    for _ in range(200):
        a, _p = f.act(wf.observation())
        wf.step(a)
        theirs.append(a)
    assert theirs == ours and len(set(ours)) > 2
