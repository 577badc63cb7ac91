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
:class:`~ucmesl_cli.selectors.learned.SafetyMask` at the current g_t. An action the
mask forbids is never run, even if it is sent: it is replaced by the allowed elite nearest to
it in descriptor space (``info["masked_request"]``).

**Scenarios** come from the selector-training seed range
(``cfg.evaluation.selector_seed_base``, disjoint from evolution and evaluation, App. A.6):
worlds of the training family with the Sec. 5.3 sensing randomisation, one scenario per
(run seed, slot, episode) on the ``seeds.SELECTOR_TRAINING`` stream.

:class:`SkillSelect` is the single (gymnasium) environment, registered as
``ucmesl/SkillSelect-v0``; :class:`SkillSelectVecEnv` is the vector form for SB3 (with
``env_method("action_masks")`` for MaskablePPO). Both sit on :class:`SelectorEpisodes`, a
small internal interface over n episodes, the n slots of one batched Mission: every decision
is one batched step of all of them, and a finished slot starts its next episode with
``Mission.reset_slots`` while the others go on.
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
from ucmesl_cli.mission.controllers import ControllerSpec
from ucmesl_cli.mission.mission import MATCH_RADIUS, Mission
from ucmesl_cli.mission.render import RENDER_FPS, RENDER_MODES, EpisodeFrames, check_render_mode
from ucmesl_cli.mission.runner import MissionChunk, ScenarioSet, chunk_worlds
from ucmesl_cli.selectors.learned import SafetyMask
from ucmesl_cli.selectors.rule import SkillLibrary, default_elite
from ucmesl_cli.sim.batch import TIME_UP, Sensing
from ucmesl_cli.sim.lidar_noise import sample_training_sensing
from ucmesl_cli.sim.world import World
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
                           sensing=Sensing.from_draws(cfg, cfg.map_elites.train_family,
                                                      sensing),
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
    """The selector's side of one slot's running training episode."""

    skill: int
    found: int = 0
    reward: float = 0.0
    decisions: int = 0
    t0: float = 0.0


class SelectorEpisodes:
    """n selector-training episodes, the n slots of one batched Mission, stepped one
    decision at a time.

    Every slot decides at the same moments: one decision is ``hold`` control steps of the
    whole batch (one batched simulator, estimator, skill forward pass and safety layer). A
    slot whose running elite becomes masked during the decision ends its decision there
    (the reward and ``control_steps`` it reports stop; with n = 1 the step returns at once)
    and, while the other slots finish theirs, is driven by the allowed elite nearest to it,
    as Rule 1 preemption would (``info["preempted"]``). A slot whose episode ends stands still
    until the step returns; the caller then restarts it (:meth:`reset_slots`).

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
        self.default = default_elite(library, sc, library.usable(sc))
        self.hold = max(1, int(round(sc.decision_period / cfg.episode.dt)))
        """Control steps per decision."""
        self.p_stay = float(sc.p_stay)
        self.rewards = (float(sc.reward_victim), float(sc.reward_collision),
                        float(sc.reward_hazard))
        self.horizon = cfg.steps_per_episode
        self.control_steps = 0
        """Control steps simulated so far (all slots)."""
        self.episodes_done = 0
        self.mission: Mission | None = None
        self.slots: list[_Episode | None] = [None] * self.n
        self.obs = np.zeros((self.n, 0))
        self.g = np.zeros((self.n, G_DIM))
        self.reseed(seed)

    def reseed(self, seed: int) -> None:
        """Restart the scenario stream and the sticky coin from ``seed``."""
        self.seed = int(seed)
        self.rng = seeds.generator(self.seed, seeds.SELECTOR_STICKY)
        self.next_episode = np.zeros(self.n, dtype=np.int64)

    def _next_scenarios(self, rows: np.ndarray) -> tuple[list[World], Sensing, np.ndarray]:
        """The next episode's world, sensing and mission seed of each slot of ``rows``."""
        worlds: list[World] = []
        parts: list[Sensing] = []
        mission_seeds: list[int] = []
        for i in rows.tolist():
            scenario, mission_seed = selector_scenario(self.cfg, self.seed, i,
                                                       int(self.next_episode[i]))
            self.next_episode[i] += 1
            chunk = MissionChunk(cfg_json=self.cfg_json, scenarios=scenario,
                                 episode_seeds=np.array([mission_seed], dtype=np.uint64),
                                 controller=ControllerSpec(kind="learned"))
            worlds += chunk_worlds(chunk)
            parts.append(scenario.sensing)
            mission_seeds.append(mission_seed)
        return worlds, Sensing.concat(parts), np.array(mission_seeds, dtype=np.uint64)

    def reset_all(self) -> np.ndarray:
        """A new Mission with every slot's next episode; the first g_t (n, 8) float32.

        Each episode's noise is seeded by its own scenario, so ``reseed`` followed by
        ``reset_all`` repeats the episodes exactly.
        """
        worlds, sensing, mission_seeds = self._next_scenarios(np.arange(self.n))
        self.mission = Mission(self.cfg, worlds, sensing, seed=mission_seeds,
                               ranges=self.ranges, blank=self.blank)
        self.obs, self.g = self.mission.reset()
        now = time.perf_counter()
        self.slots = [_Episode(skill=self.default, t0=now) for _ in range(self.n)]
        return self.observations()

    def reset_slots(self, rows: np.ndarray) -> np.ndarray:
        """Start the next episode of each slot of ``rows`` inside the running Mission; their
        first g_t (k, 8)."""
        mission = self._running()
        idx = np.asarray(rows, dtype=np.int64).reshape(-1)
        worlds, sensing, mission_seeds = self._next_scenarios(idx)
        obs, g = mission.reset_slots(idx, worlds, sensing, mission_seeds)
        self.obs[idx], self.g[idx] = obs, g
        now = time.perf_counter()
        for i in idx.tolist():
            self.slots[i] = _Episode(skill=self.default, t0=now)
        return self.observations()[idx]

    def reset_slot(self, i: int) -> np.ndarray:
        """Start slot ``i``'s next episode; its first g_t (8,). With one slot (the single
        environment) this builds a new Mission, so a seeded reset repeats its episode."""
        if self.n == 1 or self.mission is None:
            return self.reset_all()[i]
        return self.reset_slots(np.array([i]))[0]

    def observations(self) -> np.ndarray:
        """g_t of every slot as float32 in [0, 1], (n, 8)."""
        return np.clip(self.g, 0.0, 1.0).astype(np.float32)

    def observation(self, i: int) -> np.ndarray:
        """g_t of slot ``i`` as float32 in [0, 1]."""
        self._slot(i)
        return self.observations()[i]

    def _running(self) -> Mission:
        if self.mission is None:
            raise RuntimeError("reset() must be called before step()")
        return self.mission

    def _slot(self, i: int) -> _Episode:
        ep = self.slots[i]
        if ep is None or self.mission is None:
            raise RuntimeError("reset() must be called before step()")
        return ep

    def action_mask(self, i: int) -> np.ndarray:
        """(K,) bool: the elites slot ``i`` may choose now."""
        self._slot(i)
        return self.mask(self.g[i: i + 1])[0]

    def action_masks(self) -> np.ndarray:
        """(n, K) bool: the elites each slot may choose now."""
        self._running()
        return self.mask(self.g)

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
        """One decision of slot ``i`` (one slot only): (g, reward, terminated, truncated,
        info)."""
        if self.n != 1:
            raise RuntimeError("step_slot steps a single episode; use step_all for n slots")
        g, reward, terminated, truncated, infos = self.step_all(np.array([action]))
        return g[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), infos[0]

    def step_all(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                      np.ndarray, list[dict[str, Any]]]:
        """One decision of every slot: g (n, 8), reward (n,), terminated (n,), truncated
        (n,) and one info dict per slot. Every slot's episode must be running."""
        mission = self._running()
        if mission.done.any():
            raise RuntimeError("the episode has ended: reset the slot first")
        acts = np.asarray(actions, dtype=np.int64).reshape(self.n)
        n = self.n
        infos: list[dict[str, Any]] = []
        chosen = np.zeros(n, dtype=np.int64)
        for i in range(n):
            c, info = self.decide(i, int(acts[i]))
            chosen[i] = c
            infos.append(info)
        switched = np.array([c != ep.skill for c, ep in zip(chosen, self.slots, strict=True)])
        mission.note_switches(switched)
        for c, ep in zip(chosen, self.slots, strict=True):
            ep.skill = int(c)
        w_victim, w_collision, w_hazard = self.rewards
        victims = np.zeros(n, dtype=np.int64)
        collisions = np.zeros(n, dtype=np.int64)
        hazard = np.zeros(n)
        steps = np.zeros(n, dtype=np.int64)
        deciding = np.ones(n, dtype=bool)
        driving = chosen.copy()
        preempted = np.zeros(n, dtype=bool)
        found_before = np.array([ep.found for ep in self.slots], dtype=np.int64)
        for _ in range(self.hold):
            action2 = self.net.forward(self.obs, driving)
            active = ~mission.done
            self.obs, self.g, done, out = mission.step(action2)
            self.control_steps += int(active.sum())
            steps += deciding
            if out["confirmations"]:
                match = match_confirmations(mission.scored,
                                            [w.victims for w in mission.worlds], MATCH_RADIUS)
                found = np.array([int(np.isfinite(ft).sum()) for ft in match.found_time])
                gained = np.where(deciding, found - found_before, 0)
                victims += gained
                found_before = np.where(deciding, found, found_before)
            collisions += out["collided"] & deciding
            hazard += np.where(deciding, out["true_hazard"], 0.0)
            mask = self.mask(self.g)
            masked = ~mask[np.arange(n), driving]
            ended = deciding & (done | masked)
            deciding &= ~ended
            if not deciding.any():
                break
            # A slot whose elite became masked is driven by the nearest allowed one.
            for i in np.flatnonzero(masked & ~done):
                driving[i] = self.allowed(int(driving[i]), mask[i])
                preempted[i] = True
        done = mission.done
        reward = w_victim * victims + w_collision * collisions + w_hazard * hazard
        reason = mission.sim.reason
        terminated = done & ~np.isin(reason, (TIME_UP, 0))
        truncated = done & ~terminated
        for i, (ep, info) in enumerate(zip(self.slots, infos, strict=True)):
            ep.found = int(found_before[i])
            ep.reward += float(reward[i])
            ep.decisions += 1
            info.update(skill=int(chosen[i]), victims=int(victims[i]),
                        collisions=int(collisions[i]), hazard=float(hazard[i]),
                        control_steps=int(steps[i]), preempted=bool(preempted[i]))
            if done[i]:
                self.episodes_done += 1
                info["episode"] = {"r": ep.reward, "l": ep.decisions,
                                   "t": time.perf_counter() - ep.t0, "victims": ep.found}
        return self.observations(), reward.astype(np.float64), terminated, truncated, infos

    def close(self) -> None:
        self.mission = None
        self.slots = [None] * self.n


def _resolve(archive: Any, cfg: Config | str | None) -> tuple[Config, SkillLibrary,
                                                              np.ndarray | None]:
    """(config, library, ranges) from an archive path, Archive or SkillLibrary."""
    from ucmesl_cli.storage.archive_file import Archive, load_archive

    if isinstance(archive, str | Path):
        archive = load_archive(archive)
    if isinstance(cfg, str):
        cfg = load_config(cfg)
    if isinstance(archive, Archive):
        cfg = config_from_json(archive.config_json) if cfg is None else cfg
        lib = SkillLibrary.from_elites(archive.elites(), archive.grid)
        return cfg, lib, archive_ranges(archive)
    if isinstance(archive, SkillLibrary):
        if cfg is None:
            raise UcmeslError("a SkillSelect environment over a SkillLibrary needs a config")
        return cfg, archive, None
    raise UcmeslError(f"SkillSelect needs an archive file, Archive or SkillLibrary, "
                      f"not {type(archive).__name__}")


def _spaces(k: int) -> tuple[spaces.Box, spaces.Discrete]:
    return (spaces.Box(0.0, 1.0, shape=(G_DIM,), dtype=np.float32), spaces.Discrete(k))


class SkillSelect(gym.Env):
    """The selector-training environment (module docstring), one episode at a time.

    Args:
        archive: an archive file, its ``Archive`` (``load_archive``), or a
            ``SkillLibrary`` with genomes (then ``cfg`` is needed).
        cfg: config or preset name (default: the archive's own config).
        seed: run seed of the scenario stream (``reset(seed=...)`` restarts it).
        render_mode: None or ``"rgb_array"`` (:meth:`render` returns an (H, W, 3) uint8
            frame of the world, the path so far, the robot, g_t and the running elite's cell).

    Observation: g_t, ``Box(0, 1, (8,), float32)``. Action: ``Discrete(K)``, the archive's
    filled cells in ``archive.elites()`` order.
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS}

    def __init__(self, archive: Any, cfg: Config | str | None = None, *, seed: int = 0,
                 render_mode: str | None = None) -> None:
        check_render_mode(render_mode, "SkillSelect")
        self.render_mode = render_mode
        cfg, library, ranges = _resolve(archive, cfg)
        self.episodes = SelectorEpisodes(cfg, library, 1, seed, ranges)
        self.observation_space, self.action_space = _spaces(len(library))
        self._frames = EpisodeFrames() if render_mode == "rgb_array" else None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self.episodes.reseed(seed)
        obs = self.episodes.reset_slot(0)
        if self._frames is not None:
            self._frames.start(self.episodes.mission)
        return obs, {"skill": self.episodes.slots[0].skill}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        out = self.episodes.step_slot(0, int(action))
        if self._frames is not None:
            self._frames.note(self.episodes.mission)
        return out

    def render(self) -> np.ndarray | None:
        """The current frame with ``render_mode="rgb_array"`` (None without a render mode).

        A decision spans ``decision_period`` of control, so the path between two frames is
        the straight line between the poses at the decisions."""
        if self._frames is None:
            return None
        ep = self.episodes
        mission = ep._running()
        slot = ep._slot(0)
        cell = tuple(int(c) for c in ep.library.cells[slot.skill])
        return self._frames.frame(mission, skill=f"elite {slot.skill} cell {cell}")

    def action_masks(self) -> np.ndarray:
        """(K,) bool: True where the elite may be chosen now."""
        return self.episodes.action_mask(0)

    def close(self) -> None:
        self.episodes.close()
        if self._frames is not None:
            self._frames.close()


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
        return self.episodes.reset_all()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        if self._actions is None:
            raise RuntimeError("step_async must come before step_wait")
        obs, rewards, term, trunc, infos = self.episodes.step_all(self._actions)
        self._actions = None
        dones = term | trunc
        ended = np.flatnonzero(dones)
        for i in ended:
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = bool(trunc[i] and not term[i])
        if ended.size:
            obs[ended] = self.episodes.reset_slots(ended)
        return obs, rewards.astype(np.float32), dones.astype(bool), infos

    def action_masks(self) -> np.ndarray:
        """(n, K) masks of every episode."""
        return self.episodes.action_masks()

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
