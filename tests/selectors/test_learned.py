"""The learned selector: masks, the numpy policy vs SB3's, the file round trip, staleness,
the "learned" controller, and version-1 archives."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import h5py
import numpy as np
import pytest
from stable_baselines3.common.vec_env import DummyVecEnv

from tests.selectors.learned_helpers import SMOKE, save_crafted
from tests.selectors.skill_helpers import GRID, ROWS, crafted_archive, crafted_elites, skill_genomes
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.layout import G_INDEX, OBS_DIM
from ucmesl_cli.mission.controllers import build_controller
from ucmesl_cli.mission.runner import ScenarioSet, make_chunks, run_chunk
from ucmesl_cli.selectors.learned import (
    LearnedSelector,
    SafetyMask,
    SelectorWeights,
    learned_spec,
    parameter_count,
)
from ucmesl_cli.selectors.rule import SkillLibrary
from ucmesl_cli.selectors.switching import SwitchingController
from ucmesl_cli.selectors.training import build_ppo, extract_weights
from ucmesl_cli.storage.archive_file import (
    check_archive,
    load_archive,
    save_archive,
)
from ucmesl_cli.storage.hdf5 import ArchiveError
from ucmesl_cli.storage.selector_file import (
    StaleSelectorError,
    elite_ids,
    load_selector,
    read_selector,
    write_selector,
)
from ucmesl_cli.storage.selector_group import SelectorModel

GENOMES = skill_genomes(len(ROWS))
LIBRARY = SkillLibrary.from_elites(crafted_elites(GENOMES), GRID)
K = len(ROWS)
SC = SMOKE.selector


def random_weights(k: int = K, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    sizes = (8, 64, 64, k)
    names = ["pi.0", "pi.1", "head"]
    out = {}
    for name, a, b in zip(names, sizes[:-1], sizes[1:], strict=True):
        out[f"{name}.weight"] = rng.normal(size=(b, a))
        out[f"{name}.bias"] = rng.normal(size=b)
    return out


def model_for(path, weights=None) -> SelectorModel:
    data = load_archive(path)
    return SelectorModel(weights=weights or random_weights(), hidden=(64, 64),
                         config_json=SMOKE.to_json(), elite_ids=elite_ids(data),
                         trained_steps=10, target_steps=20, seed=3,
                         policy_state={"mlp_extractor.policy_net.0.weight": np.ones((64, 8))},
                         optimizer_state={"0/exp_avg": np.full(3, 0.5)},
                         optimizer_groups='[{"lr": 0.0003}]', extra={"note": "x"})


def g_rows(n: int, seed: int = 0, hazard: float = 0.0, battery: float = 1.0) -> np.ndarray:
    g = np.random.default_rng(seed).uniform(0, 1, (n, 8))
    g[:, G_INDEX["hazard"]] = hazard
    g[:, G_INDEX["battery"]] = battery
    return g


@pytest.fixture()
def archive(tmp_path):
    return save_crafted(tmp_path / "skills.h5", genomes=GENOMES)


# --------------------------------------------------------------------------- size, masks


def test_parameter_count_for_the_paper_archive_size():
    assert parameter_count(460) == 34_636  # 8*64+64 + 64*64+64 + 64*460+460
    assert parameter_count(7) == 5_191
    assert parameter_count(16, (64, 64)) == 5_776


def test_mask_rules():
    mask = SafetyMask(SC, LIBRARY)
    rho = np.array(ROWS)[:, 0]
    energy = np.array(ROWS)[:, 4]
    m = mask(np.vstack([g_rows(1), g_rows(1, hazard=0.8), g_rows(1, battery=0.1),
                        g_rows(1, hazard=0.8, battery=0.1)]))
    assert m[0].all()
    np.testing.assert_array_equal(m[1], rho < 0.30)
    np.testing.assert_array_equal(m[2], energy <= np.median(energy))
    np.testing.assert_array_equal(m[3], (rho < 0.30) & (energy <= np.median(energy)))


def test_mask_never_empties():
    risky = SkillLibrary(cells=[[5, 0, 0], [7, 0, 0]], descriptors=[[0.5, 0, 0], [0.7, 0, 0]],
                         quality=[1.0, 2.0], metrics={"S_energy": [0.9, 0.1]}, grid=GRID)
    m = SafetyMask(SC, risky)(g_rows(2, hazard=0.9, battery=0.05))
    np.testing.assert_array_equal(m, [[True, False], [True, False]])  # min rho; safety first


# ------------------------------------------------------------------ the policy in numpy


class Dummy(gym.Env):
    observation_space = gym.spaces.Box(0.0, 1.0, (8,), np.float32)
    action_space = gym.spaces.Discrete(K)

    def reset(self, *, seed=None, options=None):
        return np.zeros(8, np.float32), {}

    def step(self, action):
        return np.zeros(8, np.float32), 0.0, True, False, {}

    def action_masks(self):
        return np.ones(K, dtype=bool)


def test_numpy_policy_matches_the_sb3_policy():
    import torch

    model = build_ppo(SC, DummyVecEnv([Dummy]), seed=0)
    with torch.no_grad():  # move the head away from its near-uniform initialisation
        model.policy.action_net.weight.normal_(0.0, 1.0)
    weights = SelectorWeights.from_named(extract_weights(model.policy), (64, 64))
    assert sum(w.size + b.size for w, b in weights.layers) == parameter_count(K)
    g = g_rows(6, seed=2, hazard=0.9)
    masks = SafetyMask(SC, LIBRARY)(g)
    with torch.no_grad():
        dist = model.policy.get_distribution(torch.as_tensor(g, dtype=torch.float32),
                                             action_masks=masks)
        probs = dist.distribution.probs.numpy()
    ours = LearnedSelector(SC, LIBRARY, weights).probabilities(g)
    np.testing.assert_allclose(ours, probs, atol=1e-5)
    assert np.all(ours[~masks] == 0.0)


def test_select_is_the_masked_argmax_even_when_the_policy_prefers_a_masked_skill():
    w = random_weights()
    w["head.weight"][:] = 0.0
    w["head.bias"][:] = np.arange(K, dtype=float)  # elite 6 (rho 0.9) preferred, then 5, 4, 3
    sel = LearnedSelector(SC, LIBRARY, SelectorWeights.from_named(w, (64, 64)))
    current = np.zeros(2, dtype=np.int64)
    np.testing.assert_array_equal(sel.select(g_rows(2), current), [6, 6])
    np.testing.assert_array_equal(sel.select(g_rows(2, hazard=0.8), current), [3, 3])
    assert sel.probabilities(g_rows(1, hazard=0.8))[0, 4:].sum() == 0.0


# ------------------------------------------------------------------------ the file


def test_weights_round_trip_through_the_archive_file(archive):
    model = model_for(archive)
    write_selector(archive, model)
    back = load_selector(archive)
    assert back.weights.keys() == model.weights.keys()
    for name, arr in model.weights.items():
        np.testing.assert_array_equal(back.weights[name], arr)
    g = g_rows(20, seed=4, hazard=0.5)
    p0 = LearnedSelector(SC, LIBRARY, SelectorWeights.from_named(model.weights, (64, 64)))
    p1 = LearnedSelector(SC, LIBRARY, SelectorWeights.from_named(back.weights, back.hidden))
    np.testing.assert_array_equal(p0.probabilities(g), p1.probabilities(g))
    assert (back.trained_steps, back.target_steps, back.seed) == (10, 20, 3)
    assert back.elite_ids == model.elite_ids and back.extra == {"note": "x"}
    np.testing.assert_array_equal(back.policy_state["mlp_extractor.policy_net.0.weight"],
                                  np.ones((64, 8)))
    np.testing.assert_array_equal(back.optimizer_state["0/exp_avg"], np.full(3, 0.5))
    with h5py.File(archive, "r") as h5:
        assert h5.attrs["format_version"] == 2
        assert sorted(h5["selector"]) == ["elite_ids", "history", "optimizer_state",
                                          "policy_state", "weights"]
    check_archive(archive)  # the rest of the file is still a valid archive
    assert len(load_archive(archive).elite_grid) == K


def test_a_stale_selector_is_refused(archive):
    write_selector(archive, model_for(archive))
    data = load_archive(archive)
    changed = [g.copy() for g in GENOMES]
    changed[2].conns["weight"][0] += 0.5  # one elite's genome differs, same cells
    # an evolve --resume checkpoint: the selector group is carried over, the elites change
    save_archive(archive, crafted_archive(changed), data.config_json, data.normalization,
                 data.history, data.loop_state)
    assert read_selector(archive) is not None
    with pytest.raises(StaleSelectorError, match="stale selector") as exc:
        load_selector(archive)
    assert "\n" not in str(exc.value) and "train-selector" in str(exc.value)
    with pytest.raises(StaleSelectorError):
        learned_spec(archive)
    with pytest.raises(StaleSelectorError):  # nor can it be written back
        write_selector(archive, read_selector(archive))


def test_a_checkpoint_with_unchanged_elites_keeps_a_fresh_selector(archive):
    write_selector(archive, model_for(archive))
    data = load_archive(archive)
    save_archive(archive, data.elite_grid, data.config_json, data.normalization, data.history,
                 data.loop_state)
    assert load_selector(archive).trained_steps == 10
    save_archive(archive, data.elite_grid, data.config_json, data.normalization, data.history,
                 data.loop_state, keep_selector=False)
    assert read_selector(archive) is None


def test_wrong_weight_shapes_are_refused(archive):
    w = random_weights(k=K + 1)
    write_selector(archive, model_for(archive, w))
    with pytest.raises(ArchiveError, match="head"):
        load_selector(archive)


def test_a_version_1_archive_still_loads(tmp_path):
    path = save_crafted(tmp_path / "v1.h5", genomes=GENOMES)
    with h5py.File(path, "r+") as h5:  # the v1 layout is v2 without the optional /selector
        h5.attrs["format_version"] = np.int64(1)
    data = load_archive(path)
    assert data.header["format_version"] == 1 and len(data) == K
    assert check_archive(path).format_version == 1
    assert read_selector(path) is None
    with pytest.raises(ArchiveError, match="holds no trained selector"):
        load_selector(path)
    write_selector(path, model_for(path))  # storing a selector upgrades the file to v2
    assert load_archive(path).header["format_version"] == 2


# ------------------------------------------------------------------ the controller


class Clock:
    def __init__(self, n):
        self.n, self.t = n, 0.0
        self.done = np.zeros(n, dtype=bool)

    def note_switches(self, switched):
        return None


def test_learned_controller_from_a_spec_chooses_the_masked_argmax(archive):
    w = random_weights()
    w["head.weight"][:] = 0.0
    w["head.bias"][:] = np.arange(K, dtype=float)
    write_selector(archive, model_for(archive, w))
    for spec in (learned_spec(archive), learned_spec(load_archive(archive),
                                                     load_selector(archive))):
        assert spec.kind == "learned" and len(spec.genomes) == K
        ctrl = build_controller(spec, SMOKE, 2)
        assert isinstance(ctrl, SwitchingController)
        assert isinstance(ctrl.selector, LearnedSelector)
        clock = Clock(2)
        ctrl.reset(clock)
        obs = np.zeros((2, OBS_DIM))
        g = g_rows(2)
        g[1, G_INDEX["hazard"]] = 0.9  # Rule 1 preempts the dwell for robot 1
        ctrl.act(obs, g, clock)
        np.testing.assert_array_equal(ctrl.current, [ctrl.default, 3])
        clock.t = SMOKE.selector.dwell_time
        ctrl.act(obs, g_rows(2), clock)
        np.testing.assert_array_equal(ctrl.current, [6, 6])
    by_path = build_controller(dataclasses.replace(learned_spec(archive),
                                                   params={"path": str(archive)}), SMOKE, 1)
    assert isinstance(by_path.selector, LearnedSelector)
    with pytest.raises(UcmeslError, match="weights"):
        build_controller(dataclasses.replace(learned_spec(archive), params={}), SMOKE, 1)


def test_learned_spec_runs_a_mission_chunk(archive):
    write_selector(archive, model_for(archive))
    spec = learned_spec(archive)
    chunk = make_chunks(SMOKE, ScenarioSet.for_level(SMOKE, "rubble", "low", 2), spec,
                        seed=0, stream=1)[0]
    out = run_chunk(chunk)
    assert out["steps"].shape == (2,) and np.all(out["steps"] > 0)
