"""SkillSelect: spaces, registration, check_env, masking, sticky decisions, the vector form."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported

import ucmesl_cli.envs  # noqa: F401  (registers the environments)
from tests.selectors.learned_helpers import SMOKE, save_crafted, short_config
from tests.selectors.skill_helpers import ROWS, crafted_elites, skill_genomes
from ucmesl_cli.layout import G_INDEX
from ucmesl_cli.seeds import SEED_SPAN
from ucmesl_cli.selectors.rule import SkillLibrary
from ucmesl_cli.selectors.skill_select import (
    ENV_ID,
    SelectorEpisodes,
    SkillSelect,
    SkillSelectVecEnv,
    selector_scenario,
)

GENOMES = skill_genomes(len(ROWS))
LIBRARY = SkillLibrary.from_elites(crafted_elites(GENOMES), (10, 10, 8))
MASKED = {4, 5, 6}
"""Crafted elites with normalised rho >= 0.30 (masked while h_t >= h_crit)."""


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    return save_crafted(tmp_path_factory.mktemp("env") / "skills.h5")


def test_registered_and_check_env_passes(archive):
    assert ENV_ID == "ucmesl/SkillSelect-v0"
    env = gym.make(ENV_ID, archive=str(archive))
    assert env.observation_space == gym.spaces.Box(0.0, 1.0, (8,), np.float32)
    assert env.action_space == gym.spaces.Discrete(len(ROWS))
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=5)
    assert env.observation_space.contains(obs)
    assert env.unwrapped.action_masks().shape == (len(ROWS),)


def test_reset_with_a_seed_repeats_the_episode(archive):
    env = SkillSelect(str(archive))
    a, _ = env.reset(seed=11)
    b, _ = env.reset(seed=11)
    c, _ = env.reset(seed=12)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_training_scenarios_come_from_the_selector_seed_range():
    cfg = SMOKE
    base = cfg.evaluation.selector_seed_base
    seen = set()
    for slot in range(3):
        for ep in range(5):
            scenario, _ = selector_scenario(cfg, 0, slot, ep)
            (s,) = scenario.seeds
            assert base <= s < base + SEED_SPAN
            assert scenario.training and scenario.family == cfg.map_elites.train_family
            seen.add(s)
    assert len(seen) == 15
    assert cfg.evaluation.train_seed_base + SEED_SPAN <= base
    assert base + SEED_SPAN <= cfg.evaluation.eval_seed_base


class Spy:
    """Wraps a NetworkBatch and records which elite each forward pass runs."""

    def __init__(self, net):
        self.net = net
        self.rows: list[int] = []

    def forward(self, obs, rows):
        self.rows += [int(r) for r in rows]
        return self.net.forward(obs, rows)


def test_a_masked_skill_never_runs_even_when_requested():
    # h_crit = 0: the hazard mask holds on every step, leaving rho < 0.30 (elites 0-3);
    # the Rule 6 start elite (4) is masked, so sticky decisions must not keep it either.
    cfg = short_config(t_max=2.0, h_crit=0.0, p_stay=0.7)
    episodes = SelectorEpisodes(cfg, LIBRARY, 1, seed=3)
    spy = Spy(episodes.net)
    episodes.net = spy
    episodes.reset_slot(0)
    assert episodes.slots[0].skill == 4
    np.testing.assert_array_equal(episodes.action_mask(0), [True] * 4 + [False] * 3)
    chosen = []
    for _ in range(8):
        _, _, term, trunc, info = episodes.step_slot(0, 5)  # the policy insists on elite 5
        chosen.append(info["skill"])
        assert info["masked_request"] or info["sticky"]
        if term or trunc:
            break
    assert spy.rows and not MASKED & set(spy.rows)
    assert not MASKED & set(chosen)
    # the replacement is the allowed elite nearest to elite 5 in descriptor space
    d = LIBRARY.descriptors
    nearest = int(np.argmin(np.linalg.norm(d[:4] - d[5], axis=1)))
    assert chosen[0] == nearest


def test_sticky_decisions_keep_the_skill_with_probability_p_stay():
    cfg = short_config(h_crit=2.0, b_min=-1.0)  # no mask ever fires
    episodes = SelectorEpisodes(cfg, LIBRARY, 1, seed=7)
    episodes.reset_slot(0)
    n, kept = 10_000, 0
    for i in range(n):
        current = episodes.slots[0].skill
        chosen, info = episodes.decide(0, (current + 1 + i % 5) % len(ROWS))
        kept += chosen == current
        assert info["sticky"] == (chosen == current)
        episodes.slots[0].skill = chosen
    assert abs(kept / n - 0.7) < 0.02  # p_stay = 0.7 (Sec. 5.4.3); sd of the mean ~0.005


def test_step_runs_the_decided_skill_for_the_decision_period():
    cfg = short_config(t_max=2.0, p_stay=0.0, h_crit=2.0, b_min=-1.0, decision_period=0.3)
    episodes = SelectorEpisodes(cfg, LIBRARY, 1, seed=1)
    spy = Spy(episodes.net)
    episodes.net = spy
    g0 = episodes.reset_slot(0)
    assert g0.dtype == np.float32 and g0.shape == (8,)
    _, _, _, _, info = episodes.step_slot(0, 2)
    assert info["skill"] == 2 and info["control_steps"] == 3
    assert spy.rows == [2, 2, 2]


def test_battery_mask_keeps_only_low_energy_elites_for_a_whole_decision():
    # b_min = 1: the battery mask holds throughout; elites above the median S_energy are out
    cfg = short_config(t_max=2.0, p_stay=0.0, h_crit=2.0, b_min=1.0, decision_period=1.0)
    episodes = SelectorEpisodes(cfg, LIBRARY, 1, seed=1)
    episodes.reset_slot(0)
    mask = episodes.action_mask(0)
    energy = np.array(ROWS)[:, 4]
    np.testing.assert_array_equal(mask, energy <= np.median(energy))
    allowed = int(np.flatnonzero(mask)[0])
    _, _, _, _, info = episodes.step_slot(0, allowed)
    assert info["skill"] == allowed and info["control_steps"] == 10


class MaskAfter:
    """The real mask, except that ``elite`` is forbidden from the ``after``-th call on."""

    def __init__(self, mask, elite, after):
        self.mask, self.elite, self.after, self.calls = mask, elite, after, 0

    def __call__(self, g):
        self.calls += 1
        out = self.mask(g)
        if self.calls >= self.after:
            out[:, self.elite] = False
        return out


def test_decision_ends_early_when_the_running_skill_becomes_masked():
    cfg = short_config(t_max=2.0, p_stay=0.0, h_crit=2.0, b_min=-1.0, decision_period=1.0)
    episodes = SelectorEpisodes(cfg, LIBRARY, 1, seed=1)
    episodes.reset_slot(0)
    # call 1: the decision's own mask; calls 2.. after each control step: masked from call 4
    episodes.mask = MaskAfter(episodes.mask, elite=3, after=4)
    _, _, _, _, info = episodes.step_slot(0, 3)
    assert info["skill"] == 3 and info["control_steps"] == 3
    _, _, _, _, info = episodes.step_slot(0, 3)
    assert info["skill"] != 3 and info["masked_request"]


def test_vector_env_masks_auto_reset_and_episode_info(archive):
    cfg = short_config(t_max=0.6, decision_period=0.2)
    venv = SkillSelectVecEnv(cfg, LIBRARY, 2, seed=0)
    assert is_masking_supported(venv)
    obs = venv.reset()
    assert obs.shape == (2, 8) and obs.dtype == np.float32
    masks = get_action_masks(venv)
    assert masks.shape == (2, len(ROWS)) and masks.dtype == bool
    finished = []
    for _ in range(3):  # 0.6 s episodes of 0.2 s decisions
        obs, rewards, dones, infos = venv.step(np.array([0, 1]))
        finished.append(dones.copy())
    assert np.all(finished[-1]) and not np.any(finished[0])
    for info in infos:
        assert info["TimeLimit.truncated"]
        assert info["terminal_observation"].shape == (8,)
        assert info["episode"]["l"] == 3 and "victims" in info["episode"]
    assert venv.episodes.next_episode.tolist() == [2, 2]  # the slots were reset on their own
    assert venv.episodes_done == 2


def test_hazard_mask_follows_g():
    episodes = SelectorEpisodes(short_config(), LIBRARY, 1, seed=0)
    g = np.zeros((3, 8))
    g[:, G_INDEX["battery"]] = 1.0
    g[1, G_INDEX["hazard"]] = SMOKE.selector.h_crit
    g[2, G_INDEX["hazard"]] = SMOKE.selector.h_crit - 1e-3
    m = episodes.mask(g)
    assert m[0].all() and m[2].all()
    np.testing.assert_array_equal(m[1], np.array(ROWS)[:, 0] < 0.30)


def test_the_registered_env_trains_with_maskable_ppo(archive):
    from sb3_contrib import MaskablePPO

    env = gym.make(ENV_ID, archive=str(archive), cfg=short_config(t_max=0.6))
    model = MaskablePPO("MlpPolicy", env, n_steps=8, batch_size=8, n_epochs=1, seed=0,
                        device="cpu")
    model.learn(total_timesteps=8)
    assert model.num_timesteps == 8
    action, _ = model.predict(env.reset(seed=0)[0], action_masks=env.unwrapped.action_masks())
    assert 0 <= int(action) < len(ROWS)


def test_vector_env_slots_share_one_batched_mission_and_restart_alone():
    cfg = short_config(t_max=2.0, p_stay=0.0, h_crit=2.0, b_min=-1.0, decision_period=0.3)
    venv = SkillSelectVecEnv(cfg, LIBRARY, 2, seed=0)
    venv.reset()
    episodes = venv.episodes
    mission = episodes.mission
    assert mission.n == 2
    spy = Spy(episodes.net)
    episodes.net = spy
    venv.step(np.array([1, 2]))
    assert spy.rows == [1, 2] * 3  # one batched forward pass per control step
    np.testing.assert_allclose(mission.t, [0.3, 0.3])
    g = episodes.reset_slots(np.array([1]))
    assert g.shape == (1, 8)
    assert episodes.mission is mission and episodes.next_episode.tolist() == [1, 2]
    np.testing.assert_allclose(mission.t, [0.3, 0.0])
    assert episodes.slots[1].skill == episodes.default and episodes.slots[0].skill == 1


def test_a_slot_whose_skill_is_masked_is_preempted_while_the_other_decides_on():
    cfg = short_config(t_max=2.0, p_stay=0.0, h_crit=2.0, b_min=-1.0, decision_period=1.0)
    episodes = SelectorEpisodes(cfg, LIBRARY, 2, seed=1)
    episodes.reset_all()

    class MaskSlot0:
        """Forbids elite 3 for slot 0 from the 4th call on."""

        def __init__(self, mask):
            self.mask, self.calls = mask, 0

        def __call__(self, g):
            self.calls += 1
            out = self.mask(g)
            if self.calls >= 4 and len(out) == 2:
                out[0, 3] = False
            return out

    episodes.mask = MaskSlot0(episodes.mask)
    spy = Spy(episodes.net)
    episodes.net = spy
    _, _, _, _, infos = episodes.step_all(np.array([3, 3]))
    assert infos[0]["control_steps"] == 2 and infos[0]["preempted"]
    assert infos[1]["control_steps"] == 10 and not infos[1]["preempted"]
    slot0 = spy.rows[0::2]
    assert slot0[:2] == [3, 3] and 3 not in slot0[2:] and len(slot0) == 10
