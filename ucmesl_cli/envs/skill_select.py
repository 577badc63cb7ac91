"""``SkillSelect``: the learned selector's environment (Sec. 5.4.3) over frozen archive skills.

**One environment step is one selector decision.** The chosen elite drives the robot for
``cfg.selector.decision_period`` seconds of control (4.5 s = 45 control steps by default)
through the mission, safety layer included, and the step's reward is the sum over those
control steps:

    +10 per newly confirmed *true* victim, -5 per collision, -0.01 c_haz(s_t) per step

(``cfg.selector.reward_*``; c_haz is the true hazard, a training signal only; the policy
sees only g_t). The decision ends early when the episode ends, or when the running elite
becomes masked by the new g_t (h_t reached h_crit, or b_t fell to b_min), so the selector
may pick a safe skill at once, as Alg. 2's Rule 1 preemption lets it.

**Sticky actions** (the paper's dwell constraint): at each decision, with probability
``p_stay`` = 0.7 the robot keeps its current elite whatever the action, unless that elite is
masked now. A skill is then held for decision_period / (1 - p_stay) = 15 s on average,
tau_dwell of the rule selector. Every episode starts on the Rule 6 default elite (Alg. 2
line 2).

**Masking**: :meth:`SkillSelect.action_masks` is the
:class:`~ucmesl_cli.runtime.learned_selector.SafetyMask` at the current g_t. An action the
mask forbids is never run, even if it is sent: it is replaced by the allowed elite nearest to
it in descriptor space (``info["masked_request"]``).

**Scenarios** come from the selector-training seed range
(``cfg.evaluation.selector_seed_base``, disjoint from evolution and evaluation, App. A.6):
worlds of the training family with the Sec. 5.3 sensing randomisation, one scenario per
(run seed, slot, episode) on the ``seeds.SELECTOR_TRAINING`` stream.

:class:`SkillSelect` is the single (gymnasium) environment, registered as
``ucmesl/SkillSelect-v0``; :class:`SkillSelectVecEnv` is the vector form for SB3 (with
``env_method("action_masks")`` for MaskablePPO). Both sit on :class:`SelectorEpisodes`, a
small internal interface over n episodes. Its backing is n independent Missions of batch 1,
each reset on its own when its episode ends (the Mission has no per-slot reset yet); the
interface lets it later be swapped for one batched Mission.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from ucmesl_cli import seeds
from ucmesl_cli.config import Config, config_from_json, load_config
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.estimation.victims import match_confirmations
from ucmesl_cli.layout import G_DIM
from ucmesl_cli.runtime.controllers import ControllerSpec
from ucmesl_cli.runtime.evaluation import MissionChunk, ScenarioSet, chunk_worlds, make_sensing
from ucmesl_cli.runtime.learned_selector import SafetyMask
from ucmesl_cli.runtime.mission import MATCH_RADIUS, Mission
from ucmesl_cli.runtime.selectors import SkillLibrary, default_elite
from ucmesl_cli.sim.batch import TIME_UP
from ucmesl_cli.sim.lidar_noise import sample_training_sensing
from ucmesl_cli.skills.network import NetworkBatch

ENV_ID = "ucmesl/SkillSelect-v0"


def selector_scenario(cfg: Config, seed: int, slot: int, episode: int
                      ) -> tuple[ScenarioSet, int]:
    """The scenario (one episode) and mission seed of training episode ``episode`` of
    ``slot`` under run ``seed``, from the selector-training seed range."""
    a, b = seeds.sequence(seed, seeds.SELECTOR_TRAINING, slot, episode).generate_state(2)
    rng = seeds.generator(seed, seeds.SELECTOR_SENSING, slot, episode)
    sensing = sample_training_sensing(cfg, 1, rng)
    scenario = ScenarioSet(family=cfg.map_elites.train_family,
                           seeds=[cfg.evaluation.selector_seed_base + int(a) % seeds.SEED_SPAN],
                           sensing={k: np.asarray(v) for k, v in sensing.items()},
                           training=True)
    return scenario, int(b)


def archive_ranges(data: Any) -> np.ndarray | None:
    """(3, 2) descriptor p1/p99 of an archive's normalisation (None if unknown)."""
    norm = getattr(data, "normalization", None)
    if not norm:
        return None
    return np.array([norm["rho"], norm["eta"], norm["kappa"]], dtype=np.float64)


@dataclasses.dataclass
class _Episode:
    """One running training episode (a Mission of batch 1)."""

    mission: Mission
    victims: list[np.ndarray]
    obs: np.ndarray
    g: np.ndarray
    skill: int
    found: int = 0
    reward: float = 0.0
    decisions: int = 0
    t0: float = 0.0


class SelectorEpisodes:
    """n independent selector-training episodes stepped one decision at a time.

    Args:
        cfg: resolved config.
        library: the frozen elites (with genomes).
        n: number of episodes side by side.
        seed: run seed of scenarios and the sticky coin.
        ranges: (3, 2) descriptor p1/p99 for the missions' metrics.
        blank: ablation groups zeroed in o_t and g_t (Table 3): the selector and the mask
            see the blanked g_t, the skills the blanked o_t.
    """

    def __init__(self, cfg: Config, library: SkillLibrary, n: int, seed: int,
                 ranges: np.ndarray | None = None, blank: tuple[str, ...] = ()) -> None:
        if library.genomes is None:
            raise UcmeslError("selector training needs the elites' genomes")
        if library.grid is None:
            library = dataclasses.replace(library, grid=cfg.descriptor.grid)
        self.cfg = cfg
        self.cfg_json = cfg.to_json()
        self.library = library
        self.n = int(n)
        self.k = len(library)
        self.ranges = ranges
        self.blank = tuple(blank)
        sc = cfg.selector
        self.net = NetworkBatch.from_genomes(library.genomes, v_max=cfg.robot.v_max,
                                             omega_max=cfg.robot.omega_max)
        self.mask = SafetyMask(sc, library)
        self.default = default_elite(library, sc)
        self.hold = max(1, int(round(sc.decision_period / cfg.episode.dt)))
        """Control steps per decision."""
        self.p_stay = float(sc.p_stay)
        self.rewards = (float(sc.reward_victim), float(sc.reward_collision),
                        float(sc.reward_hazard))
        self.horizon = cfg.steps_per_episode
        self.control_steps = 0
        """Control steps simulated so far (all slots)."""
        self.episodes_done = 0
        self.slots: list[_Episode | None] = [None] * self.n
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        """Restart the scenario stream and the sticky coin from ``seed``."""
        self.seed = int(seed)
        self.rng = seeds.generator(self.seed, seeds.SELECTOR_STICKY)
        self.next_episode = np.zeros(self.n, dtype=np.int64)

    def reset_slot(self, i: int) -> np.ndarray:
        """Start slot ``i``'s next episode; its first g_t (8,)."""
        scenario, mission_seed = selector_scenario(self.cfg, self.seed, i,
                                                   int(self.next_episode[i]))
        self.next_episode[i] += 1
        chunk = MissionChunk(cfg_json=self.cfg_json, scenarios=scenario, seed=mission_seed,
                             controller=ControllerSpec(kind="learned"))
        worlds = chunk_worlds(chunk)
        mission = Mission(self.cfg, worlds, make_sensing(self.cfg, scenario),
                          seed=mission_seed, ranges=self.ranges, blank=self.blank)
        obs, g = mission.reset()
        self.slots[i] = _Episode(mission=mission, victims=[w.victims for w in worlds],
                                 obs=obs, g=g, skill=self.default, t0=time.perf_counter())
        return self.observation(i)

    def observation(self, i: int) -> np.ndarray:
        """g_t of slot ``i`` as float32 in [0, 1]."""
        return np.clip(self._slot(i).g[0], 0.0, 1.0).astype(np.float32)

    def _slot(self, i: int) -> _Episode:
        ep = self.slots[i]
        if ep is None:
            raise RuntimeError("reset() must be called before step()")
        return ep

    def action_mask(self, i: int) -> np.ndarray:
        """(K,) bool: the elites slot ``i`` may choose now."""
        return self.mask(self._slot(i).g)[0]

    def allowed(self, action: int, mask: np.ndarray) -> int:
        """``action`` if the mask allows it, else the allowed elite nearest in descriptor."""
        if mask[action]:
            return action
        d = self.library.descriptors
        dist = np.linalg.norm(d - d[action], axis=1)
        return int(np.flatnonzero(mask)[np.argmin(dist[mask])])

    def decide(self, i: int, action: int) -> tuple[int, dict[str, Any]]:
        """The elite slot ``i`` runs for its next decision when the policy sends ``action``.

        With probability ``p_stay`` (one draw of the sticky coin per decision) the current
        elite is kept, unless the mask forbids it now; otherwise ``action``, or the allowed
        elite nearest to it if the mask forbids ``action``.
        """
        ep = self._slot(i)
        action = int(action)
        if not 0 <= action < self.k:
            raise ValueError(f"action {action} outside the {self.k} elites")
        mask = self.action_mask(i)
        stay = bool(self.rng.random() < self.p_stay) and bool(mask[ep.skill])
        chosen = ep.skill if stay else self.allowed(action, mask)
        return chosen, {"requested": action, "sticky": stay,
                        "masked_request": not stay and not mask[action]}

    def step_slot(self, i: int, action: int) -> tuple[np.ndarray, float, bool, bool,
                                                      dict[str, Any]]:
        """One decision of slot ``i``: (g, reward, terminated, truncated, info)."""
        ep = self._slot(i)
        if ep.mission.done.all():
            raise RuntimeError("the episode has ended: reset the slot first")
        chosen, info = self.decide(i, action)
        ep.mission.note_switches(np.array([chosen != ep.skill]))
        ep.skill = chosen
        w_victim, w_collision, w_hazard = self.rewards
        reward, victims, collisions, hazard, steps = 0.0, 0, 0, 0.0, 0
        rows = np.array([chosen])
        done = False
        for _ in range(self.hold):
            action2 = self.net.forward(ep.obs, rows)
            ep.obs, ep.g, d, out = ep.mission.step(action2)
            steps += 1
            if out["confirmations"]:
                found = int(np.isfinite(match_confirmations(
                    ep.mission.scored, ep.victims, MATCH_RADIUS).found_time[0]).sum())
                victims += found - ep.found
                ep.found = found
            collisions += int(out["collided"][0])
            hazard += float(out["true_hazard"][0])
            done = bool(d[0])
            if done or not self.mask(ep.g)[0, chosen]:
                break
        self.control_steps += steps
        reward = w_victim * victims + w_collision * collisions + w_hazard * hazard
        ep.reward += reward
        ep.decisions += 1
        reason = int(ep.mission.sim.reason[0])
        terminated = done and reason not in (TIME_UP, 0)
        truncated = done and not terminated
        info.update(skill=chosen, victims=victims, collisions=collisions, hazard=hazard,
                    control_steps=steps)
        if done:
            self.episodes_done += 1
            info["episode"] = {"r": ep.reward, "l": ep.decisions,
                               "t": time.perf_counter() - ep.t0, "victims": ep.found}
        return self.observation(i), float(reward), terminated, truncated, info

    def close(self) -> None:
        self.slots = [None] * self.n


def _resolve(archive: Any, cfg: Config | str | None) -> tuple[Config, SkillLibrary,
                                                              np.ndarray | None]:
    """(config, library, ranges) from an archive path, ArchiveData or SkillLibrary."""
    from ucmesl_cli.storage.archive_file import ArchiveData, load_archive

    if isinstance(archive, str | Path):
        archive = load_archive(archive)
    if isinstance(cfg, str):
        cfg = load_config(cfg)
    if isinstance(archive, ArchiveData):
        cfg = config_from_json(archive.config_json) if cfg is None else cfg
        lib = SkillLibrary.from_elites(archive.archive.elites(), archive.archive.grid)
        return cfg, lib, archive_ranges(archive)
    if isinstance(archive, SkillLibrary):
        if cfg is None:
            raise UcmeslError("a SkillSelect environment over a SkillLibrary needs a config")
        return cfg, archive, None
    raise UcmeslError(f"SkillSelect needs an archive file, ArchiveData or SkillLibrary, "
                      f"not {type(archive).__name__}")


def _spaces(k: int) -> tuple[spaces.Box, spaces.Discrete]:
    return (spaces.Box(0.0, 1.0, shape=(G_DIM,), dtype=np.float32), spaces.Discrete(k))


class SkillSelect(gym.Env):
    """The selector-training environment (module docstring), one episode at a time.

    Args:
        archive: an archive file, its ``ArchiveData`` (``load_archive``), or a
            ``SkillLibrary`` with genomes (then ``cfg`` is needed).
        cfg: config or preset name (default: the archive's own config).
        seed: run seed of the scenario stream (``reset(seed=...)`` restarts it).

    Observation: g_t, ``Box(0, 1, (8,), float32)``. Action: ``Discrete(K)``, the archive's
    filled cells in ``archive.elites()`` order.
    """

    metadata = {"render_modes": []}
    render_mode = None

    def __init__(self, archive: Any, cfg: Config | str | None = None, *, seed: int = 0) -> None:
        cfg, library, ranges = _resolve(archive, cfg)
        self.episodes = SelectorEpisodes(cfg, library, 1, seed, ranges)
        self.observation_space, self.action_space = _spaces(len(library))

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.episodes.reseed(seed)
        obs = self.episodes.reset_slot(0)
        return obs, {"skill": self.episodes.slots[0].skill}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self.episodes.step_slot(0, int(action))

    def action_masks(self) -> np.ndarray:
        """(K,) bool: True where the elite may be chosen now."""
        return self.episodes.action_mask(0)

    def close(self) -> None:
        self.episodes.close()


class SkillSelectVecEnv(VecEnv):
    """n selector-training episodes as an SB3 ``VecEnv`` (auto-reset, action masks).

    ``env_method("action_masks")`` returns one (K,) mask per episode, as MaskablePPO asks.
    Finished episodes are reset on their own; the last g_t is in
    ``info["terminal_observation"]``, time-up in ``info["TimeLimit.truncated"]``.
    """

    def __init__(self, cfg: Config, library: SkillLibrary, n: int, *, seed: int = 0,
                 ranges: np.ndarray | None = None, blank: tuple[str, ...] = ()) -> None:
        self.episodes = SelectorEpisodes(cfg, library, n, seed, ranges, blank)
        self.render_mode = None
        obs_space, act_space = _spaces(len(library))
        super().__init__(n, obs_space, act_space)
        self._actions: np.ndarray | None = None

    @property
    def control_steps(self) -> int:
        return self.episodes.control_steps

    @property
    def episodes_done(self) -> int:
        return self.episodes.episodes_done

    def reset(self) -> np.ndarray:
        if self._seeds[0] is not None:
            self.episodes.reseed(int(self._seeds[0]))
        self._reset_seeds()
        return np.stack([self.episodes.reset_slot(i) for i in range(self.num_envs)])

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        if self._actions is None:
            raise RuntimeError("step_async must come before step_wait")
        obs, rewards, dones, infos = [], [], [], []
        for i, a in enumerate(self._actions):
            o, r, term, trunc, info = self.episodes.step_slot(i, int(a))
            if term or trunc:
                info["terminal_observation"] = o
                info["TimeLimit.truncated"] = trunc and not term
                o = self.episodes.reset_slot(i)
            obs.append(o)
            rewards.append(r)
            dones.append(term or trunc)
            infos.append(info)
        self._actions = None
        return (np.stack(obs), np.asarray(rewards, dtype=np.float32),
                np.asarray(dones, dtype=bool), infos)

    def action_masks(self) -> np.ndarray:
        """(n, K) masks of every episode."""
        return np.stack([self.episodes.action_mask(i) for i in range(self.num_envs)])

    def close(self) -> None:
        self.episodes.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        idx = list(self._get_indices(indices))
        if attr_name == "action_masks":
            return [(lambda i=i: self.episodes.action_mask(i)) for i in idx]
        return [getattr(self, attr_name) for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None,
                   **method_kwargs: Any) -> list[Any]:
        idx = list(self._get_indices(indices))
        if method_name == "action_masks":
            return [self.episodes.action_mask(i) for i in idx]
        raise AttributeError(f"SkillSelectVecEnv has no per-episode method {method_name!r}")

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]


__all__ = ["ENV_ID", "SelectorEpisodes", "SkillSelect", "SkillSelectVecEnv", "archive_ranges",
           "selector_scenario"]
