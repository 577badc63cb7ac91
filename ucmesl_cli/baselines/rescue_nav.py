"""``RescueNav``: the rescue mission as a reinforcement-learning environment (Sec. 3, 7.4).

The agent sees o_t (Sec. 5.1, ``OBS_DIM`` = 132 values in [-1, 1]) and outputs a continuous
(v, omega), rewarded by Eq. 1-6 (:mod:`ucmesl_cli.mission.reward`). The safety layer
(Sec. 5.5) sits between the policy and the robot inside :class:`Mission.step` and cannot be
bypassed; the reward's energy term uses the action the robot applied.

Action space: the normalised box [-1, 1]^2 (what PPO's Gaussian and SAC's tanh squash are
built for), mapped affinely onto [0, v_max] x [-omega_max, omega_max] by :func:`to_velocity`
(a = -1 is standing still, a = 1 full speed).

Episodes end as the mission defines them (``BatchSim.reason``): the early terminations of
Sec. 5.3 (collisions, stuck, hazard budget) and an empty battery are *terminations*;
reaching T_max is a *truncation* (the state is not terminal, values are bootstrapped).

Domain randomisation (Sec. 5.3, 7.4, "over all scenario parameters"): every episode draws a
family uniformly, a world seed from the training range (``cfg.evaluation.train_seed_base``,
disjoint from selector training and evaluation, App. A.6), heat intensities from the Sec. 5.3
range, and the Sec. 5.3 sensing randomisation (dropout, range noise raised to the family's
floor, FP scale, comms outages) for that family; comms outages are on in every family.

Two forms share one backing, :class:`BatchedMissions`:

* :class:`RescueNav`, a gymnasium ``Env`` (one episode at a time), registered as
  ``ucmesl/RescueNav-v0``;
* :class:`RescueNavVec`, a Stable-Baselines3 ``VecEnv`` of K sub-missions that reset on
  their own when their episode ends.

The K sub-missions are the K slots of one batched Mission: every control step is one batched
simulator, estimator and safety-layer step for all of them, and a slot whose episode ended
starts its next scenario with ``Mission.reset_slots`` while the others go on. Each
sub-mission's noise comes from streams keyed by its scenario's mission seed
(:mod:`ucmesl_cli.streams`), so a slot's draws do not depend on the other slots. On 2 shared
cores, run with one numba thread
(``ucmesl_cli.baselines.rl.single_threaded()``, as training does).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from ucmesl_cli import seeds
from ucmesl_cli.config import FAMILIES, Config, load_config
from ucmesl_cli.layout import OBS_DIM
from ucmesl_cli.mission.mission import MATCH_RADIUS, Mission
from ucmesl_cli.mission.render import RENDER_FPS, RENDER_MODES, EpisodeFrames, check_render_mode
from ucmesl_cli.mission.reward import MissionReward
from ucmesl_cli.sim.batch import REASON_NAMES, RUNNING, TIME_UP, Sensing
from ucmesl_cli.sim.comms import default_outage_rate
from ucmesl_cli.sim.generate import generate_world
from ucmesl_cli.sim.lidar_noise import TRAIN_FP_LEVELS, sensing_params
from ucmesl_cli.sim.world import World

ENV_ID = "ucmesl/RescueNav-v0"
"""The registered gymnasium id."""


def observation_space() -> gym.spaces.Box:
    """o_t: ``OBS_DIM`` float32 values in [-1, 1] (Sec. 5.1; docs/observation.md)."""
    return gym.spaces.Box(-1.0, 1.0, shape=(OBS_DIM,), dtype=np.float32)


def action_space() -> gym.spaces.Box:
    """The normalised action box [-1, 1]^2 (see :func:`to_velocity`)."""
    return gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def to_velocity(action: np.ndarray, v_max: float, omega_max: float) -> np.ndarray:
    """(B, 2) normalised actions in [-1, 1] -> (B, 2) raw (v, omega) in robot units.

    v = (a_0 + 1) / 2 * v_max in [0, v_max]; omega = a_1 * omega_max. Values outside the box
    are clipped first.
    """
    a = np.clip(np.asarray(action, dtype=np.float64).reshape(-1, 2), -1.0, 1.0)
    return np.column_stack([(a[:, 0] + 1.0) * 0.5 * v_max, a[:, 1] * omega_max])


def rl_world_config(cfg: Config) -> Config:
    """``cfg`` with every family's heat intensities drawn from the Sec. 5.3 training range."""
    heat = tuple(cfg.map_elites.train_heat_intensity)
    fams = {name: dataclasses.replace(cfg.scenarios.family(name), heat_intensity=heat)
            for name in FAMILIES}
    return dataclasses.replace(cfg, scenarios=dataclasses.replace(cfg.scenarios, **fams))


def sample_sensing(cfg: Config, family: str, rng: np.random.Generator) -> dict[str, float]:
    """One episode's Sec. 5.3 sensing randomisation for ``family``: the draws
    ``Sensing.from_draws`` takes (``dropout``, ``noise``, ``max_range``, ``fp_scale``,
    ``outage_rate``).

    As ``sim.lidar_noise.sample_training_sensing`` for the QD training family, but with the
    LiDAR range and noise floor of ``family``. With ``map_elites.randomize_sensing`` off, the
    evaluation level (``cfg.evaluation.degradation``) and the Sec. 7.3 outage rate.
    """
    me = cfg.map_elites
    fam = cfg.scenarios.family(family)
    if not me.randomize_sensing:
        out = sensing_params(cfg, family, cfg.evaluation.degradation)
        rate = cfg.comms.outage_rate
        out["outage_rate"] = float(default_outage_rate(cfg.comms) if rate is None else rate)
        return out
    fp_lo, fp_hi = (cfg.degradation.fp_scale(level) for level in TRAIN_FP_LEVELS)
    return {
        "dropout": float(rng.uniform(*me.train_dropout)),
        "noise": float(max(rng.uniform(*me.train_noise), fam.lidar_noise_floor)),
        "max_range": float(fam.lidar_max_range),
        "fp_scale": float(rng.uniform(fp_lo, fp_hi)),
        "outage_rate": float(rng.uniform(*me.train_outage_rate)),
    }


@dataclass(frozen=True)
class Scenario:
    """One training episode: which world, which sensing, which noise seed."""

    family: str
    world_seed: int
    """Scenario seed inside the training range."""
    sensing: Sensing
    """The episode's sensing conditions (one row, ``Sensing.from_draws`` of the draws of
    :func:`sample_sensing`)."""
    mission_seed: int
    """Seed of the episode's sensor and estimation noise."""


class ScenarioSampler:
    """Draws training scenarios (Sec. 5.3, 7.4) from one generator.

    Args:
        cfg: resolved config.
        rng: the generator (normally ``seeds.generator(seed, seeds.RL_SCENARIOS, index)``).
        families: the families to draw from, uniformly (default: all three).
    """

    def __init__(self, cfg: Config, rng: np.random.Generator,
                 families: Sequence[str] = FAMILIES) -> None:
        self.cfg = cfg
        self.rng = rng
        self.families = tuple(families)

    @classmethod
    def for_slot(cls, cfg: Config, seed: int, *index: int) -> ScenarioSampler:
        """The sampler of sub-mission ``index`` under run ``seed``."""
        return cls(cfg, seeds.generator(seed, seeds.RL_SCENARIOS, *index))

    def draw(self) -> Scenario:
        """The next scenario."""
        rng = self.rng
        family = self.families[int(rng.integers(len(self.families)))]
        world_seed = (self.cfg.evaluation.train_seed_base
                      + int(rng.integers(seeds.SEED_SPAN)))
        sensing = Sensing.from_draws(self.cfg, family, sample_sensing(self.cfg, family, rng))
        return Scenario(family=family, world_seed=world_seed, sensing=sensing,
                        mission_seed=int(rng.integers(2**31 - 1)))


class BatchedMissions:
    """K sub-missions as the K slots of one batched Mission, each with its own episodes.

    The one place that knows how sub-missions are backed (see the module docstring). All
    slots step together (one batched simulator, estimator and safety layer); a slot whose
    episode ended is restarted on its own with :meth:`Mission.reset_slots`, so the batch
    stays full. :meth:`start_all` builds a new Mission (the seeded start of a run or of
    ``reset(seed=...)``); :meth:`start` restarts single slots inside the running one.

    Args:
        cfg: resolved config.
        n: number of sub-missions K.
        safety: apply the safety layer (default ``cfg.safety.enabled``).
        blank: ablation groups zeroed in o_t (Table 3).
    """

    def __init__(self, cfg: Config, n: int, *, safety: bool | None = None,
                 blank: Sequence[str] = ()) -> None:
        self.cfg = cfg
        self.world_cfg = rl_world_config(cfg)
        self.n = int(n)
        self.safety = safety
        self.blank = tuple(blank)
        self.mission: Mission | None = None
        self.reward = MissionReward(cfg.reward, MATCH_RADIUS)
        self.scenarios: list[Scenario | None] = [None] * self.n
        self._obs = np.zeros((self.n, OBS_DIM), dtype=np.float32)

    def _episodes(self, scenarios: Sequence[Scenario]) -> tuple[list[World], Sensing]:
        """The worlds and sensing rows of ``scenarios``."""
        worlds = [generate_world(s.family, s.world_seed, self.world_cfg) for s in scenarios]
        return worlds, Sensing.concat([s.sensing for s in scenarios])

    def start_all(self, scenarios: Sequence[Scenario]) -> np.ndarray:
        """A new Mission with one episode per slot; the first o_t (K, OBS_DIM) float32.

        Each episode's sensor and estimation noise is seeded by its scenario's mission seed.
        """
        if len(scenarios) != self.n:
            raise ValueError(f"start_all needs {self.n} scenarios, got {len(scenarios)}")
        worlds, sensing = self._episodes(scenarios)
        mission = Mission(self.cfg, worlds, sensing,
                          seed=np.array([s.mission_seed for s in scenarios], dtype=np.uint64),
                          safety=self.safety, blank=self.blank)
        obs, _ = mission.reset()
        self.reward.reset(mission)
        self.mission = mission
        self.scenarios = list(scenarios)
        self._obs = _obs(obs)
        return self._obs.copy()

    def start(self, rows: Sequence[int], scenarios: Sequence[Scenario]) -> np.ndarray:
        """Begin a new episode in each slot of ``rows``; their first o_t (k, OBS_DIM)."""
        mission = self._running()
        idx = np.asarray(rows, dtype=np.int64).reshape(-1)
        worlds, sensing = self._episodes(scenarios)
        obs, _ = mission.reset_slots(idx, worlds, sensing,
                                     np.array([s.mission_seed for s in scenarios], dtype=np.uint64))
        self.reward.reset_rows(mission, idx)
        for i, s in zip(idx.tolist(), scenarios, strict=True):
            self.scenarios[i] = s
        self._obs[idx] = _obs(obs)
        return self._obs[idx].copy()

    def _running(self) -> Mission:
        if self.mission is None:
            raise RuntimeError("the sub-missions were not started")
        return self.mission

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                  list[dict[str, Any]]]:
        """Step every sub-mission with raw (v, omega) ``actions`` (K, 2).

        Returns:
            o_t (K, OBS_DIM) float32, reward (K,), termination reason (K,) int
            (``RUNNING`` while the episode goes on; codes of ``sim.batch``), and per
            sub-mission an info dict (the reward terms; at the end also ``victims``,
            ``coverage`` and ``termination``). Every slot must be running: restart the
            finished ones with :meth:`start` first.
        """
        mission = self._running()
        if mission.done.any():
            ended = np.flatnonzero(mission.done).tolist()
            raise RuntimeError(f"sub-missions {ended} have ended; start new episodes")
        active = np.ones(self.n, dtype=bool)
        o, _, done, info = mission.step(np.asarray(actions, dtype=np.float64).reshape(self.n, 2))
        r, terms = self.reward.step(mission, info, active)
        self._obs = _obs(o)
        reason = np.where(done, mission.sim.reason, RUNNING).astype(np.int64)
        infos: list[dict[str, Any]] = []
        coverage = mission.coverage() if done.any() else None
        for i in range(self.n):
            out: dict[str, Any] = {"reward_terms": {k: float(v[i]) for k, v in terms.items()}}
            if done[i]:
                out.update(self.episode_info(i, coverage))
            infos.append(out)
        return self._obs.copy(), r.copy(), reason, infos

    def episode_info(self, i: int, coverage: np.ndarray | None = None) -> dict[str, Any]:
        """Outcome of sub-mission ``i``'s episode so far (``coverage``: the Mission's
        (K,) coverage of this step, if already computed)."""
        mission = self._running()
        scenario = self.scenarios[i]
        cov = mission.coverage() if coverage is None else coverage
        return {"victims": int(self.reward.victims[i]),
                "coverage": float(cov[i]),
                "termination": REASON_NAMES[int(mission.sim.reason[i])],
                "family": scenario.family if scenario else None}

    def close(self) -> None:
        self.mission = None


def _obs(o: np.ndarray) -> np.ndarray:
    return np.clip(np.asarray(o, dtype=np.float32), -1.0, 1.0)


def _split(reason: int) -> tuple[bool, bool]:
    """(terminated, truncated) for a termination reason code."""
    return reason not in (RUNNING, TIME_UP), reason == TIME_UP


def _config(cfg: Config | None, preset: str | None) -> Config:
    if cfg is not None and preset is not None:
        raise ValueError("pass either cfg or preset, not both")
    return cfg if cfg is not None else load_config(preset or "paper")


class RescueNav(gym.Env):
    """One rescue episode at a time, as a gymnasium environment (``ucmesl/RescueNav-v0``).

    Args:
        cfg: resolved config (or ``preset``, default "paper").
        preset: a preset name instead of ``cfg``.
        seed: run seed of the scenario stream when ``reset`` gets none (default ``cfg.seed``).
        index: which sub-mission stream of the run this environment draws from.
        safety: apply the safety layer (default ``cfg.safety.enabled``).
        blank: ablation groups zeroed in o_t.
        render_mode: None or ``"rgb_array"`` (:meth:`render` returns an (H, W, 3) uint8
            frame of the world, the path so far, the robot and g_t; ``mission/render.py``).
    """

    metadata = {"render_modes": RENDER_MODES, "render_fps": RENDER_FPS}

    def __init__(self, cfg: Config | None = None, *, preset: str | None = None,
                 seed: int | None = None, index: int = 0, safety: bool | None = None,
                 blank: Sequence[str] = (), render_mode: str | None = None) -> None:
        check_render_mode(render_mode, "RescueNav")
        self.cfg = _config(cfg, preset)
        self.render_mode = render_mode
        self.observation_space = observation_space()
        self.action_space = action_space()
        self.index = int(index)
        self._seed = self.cfg.seed if seed is None else int(seed)
        self._backing = BatchedMissions(self.cfg, 1, safety=safety, blank=blank)
        self._sampler: ScenarioSampler | None = None
        self._ended = True
        self._frames = EpisodeFrames() if render_mode == "rgb_array" else None

    @property
    def mission(self) -> Mission | None:
        """The running Mission (batch 1; None before the first reset)."""
        return self._backing.mission

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None or self._sampler is None:
            base = self._seed if seed is None else int(seed)
            self._sampler = ScenarioSampler.for_slot(self.cfg, base, self.index)
        scenario = self._sampler.draw()
        obs = self._backing.start_all([scenario])
        self._ended = False
        if self._frames is not None:
            self._frames.start(self._backing.mission)
        return obs[0], {"family": scenario.family, "world_seed": scenario.world_seed}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._ended:
            raise RuntimeError("the episode has ended; call reset()")
        cfg = self.cfg.robot
        raw = to_velocity(np.asarray(action).reshape(1, 2), cfg.v_max, cfg.omega_max)
        obs, reward, reason, infos = self._backing.step(raw)
        terminated, truncated = _split(int(reason[0]))
        self._ended = terminated or truncated
        if self._frames is not None:
            self._frames.note(self._backing.mission)
        return obs[0], float(reward[0]), terminated, truncated, infos[0]

    def render(self) -> np.ndarray | None:
        """The current frame with ``render_mode="rgb_array"`` (None without a render mode)."""
        if self._frames is None:
            return None
        return self._frames.frame(self._backing._running())

    def close(self) -> None:
        self._backing.close()
        if self._frames is not None:
            self._frames.close()


class RescueNavVec(VecEnv):
    """K rescue sub-missions as a Stable-Baselines3 ``VecEnv`` with automatic resets.

    A finished sub-mission starts its next scenario at once; as SB3 expects, the info of that
    step carries ``terminal_observation`` and ``TimeLimit.truncated`` (T_max reached), plus
    the episode's ``victims``, ``coverage`` and ``termination``.

    Args:
        cfg: resolved config.
        n_envs: number of sub-missions K.
        seed: run seed of the scenario streams (default ``cfg.seed``).
        segment: extra stream index, so that a resumed run draws new scenarios.
        safety: apply the safety layer (default ``cfg.safety.enabled``).
        blank: ablation groups zeroed in o_t.
    """

    def __init__(self, cfg: Config, n_envs: int, *, seed: int | None = None, segment: int = 0,
                 safety: bool | None = None, blank: Sequence[str] = ()) -> None:
        if n_envs < 1:
            raise ValueError(f"n_envs must be >= 1, got {n_envs}")
        self.render_mode = None  # read back by VecEnv.__init__
        super().__init__(n_envs, observation_space(), action_space())
        self.cfg = cfg
        self.run_seed = cfg.seed if seed is None else int(seed)
        self.segment = int(segment)
        self._backing = BatchedMissions(cfg, n_envs, safety=safety, blank=blank)
        self._samplers = [ScenarioSampler.for_slot(cfg, self.run_seed, i, self.segment)
                          for i in range(n_envs)]
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        for i, s in enumerate(self._seeds):
            if s is not None:
                self._samplers[i] = ScenarioSampler.for_slot(self.cfg, int(s), i, self.segment)
        self._reset_seeds()
        self._reset_options()
        return self._backing.start_all([s.draw() for s in self._samplers])

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        if self._actions is None:
            raise RuntimeError("step_async must be called before step_wait")
        robot = self.cfg.robot
        raw = to_velocity(self._actions, robot.v_max, robot.omega_max)
        self._actions = None
        obs, reward, reason, infos = self._backing.step(raw)
        dones = reason != RUNNING
        ended = np.flatnonzero(dones)
        for i in ended:
            terminated, truncated = _split(int(reason[i]))
            infos[i]["terminal_observation"] = obs[i].copy()
            infos[i]["TimeLimit.truncated"] = truncated and not terminated
        if ended.size:
            # The finished slots start their next scenarios together, in slot order.
            obs[ended] = self._backing.start(ended, [self._samplers[i].draw() for i in ended])
        return obs, reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self._backing.close()

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None,
                   **method_kwargs) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs)
                for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    @property
    def mission(self) -> Mission | None:
        """The batched Mission whose slots are the sub-missions (None before reset)."""
        return self._backing.mission


__all__ = ["BatchedMissions", "ENV_ID", "RescueNav", "RescueNavVec", "Scenario",
           "ScenarioSampler", "action_space", "observation_space", "rl_world_config",
           "sample_sensing", "to_velocity"]
