"""The jobs of the command line as library functions: one function per command.

``evolve`` (Alg. 1), ``normalize`` (App. A.1), ``train_selector`` (Sec. 5.4.3),
``train_baseline`` (Sec. 7.4), ``evaluate`` (Tables 1-2) and ``ablate`` (Table 3) each check
their inputs (a one-line :class:`~ucmesl_cli.errors.UcmeslError` on bad input, before any
work), take the output's lock, run, write their file and return a small result. What a
command prints comes from two hooks:

- ``progress``: a callable that receives a :class:`JobEvent` for every note (``kind
  "note"``, one line of ``text``), and for the job's progress bars: ``"open"`` a group of
  bars, ``"start"`` a task in it (``total``, ``completed``), ``"update"`` its progress (and
  ``info``, a one-line status; ``data`` holds the raw numbers), ``"close"`` the group.
  ``ucmesl`` passes one that draws rich bars; ``None`` runs silently.
- ``should_stop``: polled at safe points; when it turns true the job stops there, keeps
  what it finished (a checkpoint) and returns a result whose ``interrupted`` (or
  ``complete``) says so. ``ucmesl`` turns Ctrl-C and SIGTERM into it.

The results are the files the commands write, bit for bit: ``evolve(...)`` with the
options of ``ucmesl evolve`` gives the archive the command gives.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ucmesl_cli.config import DEGRADATION_LEVELS, FAMILIES, Config, config_from_json
from ucmesl_cli.errors import UcmeslError
from ucmesl_cli.experiments.checks import (
    check_family,
    check_h5_output,
    check_level,
    check_output,
    check_positive,
    check_resume_options,
    check_run_options,
    config_difference,
    resolve_config,
)

if TYPE_CHECKING:  # the numerical stack loads when a job runs
    import numpy as np

    from ucmesl_cli.experiments.evaluate import EvaluationPlan
    from ucmesl_cli.parallel.executors import Executor
    from ucmesl_cli.storage.selector_group import SelectorModel


@dataclass(frozen=True)
class JobEvent:
    """One thing a running job reports (see the module's docstring for the kinds)."""

    kind: str
    """``"note"``, ``"open"``, ``"start"``, ``"update"`` or ``"close"`` (and ``"result"``
    from :func:`ucmesl_cli.experiments.study.reproduce`: a job of the study ended,
    ``data["result"]`` is what it returned)."""
    task: str = ""
    """The task (also the bar's label), or for ``"open"`` the group's name."""
    completed: float = 0
    total: float | None = None
    info: str | None = None
    """A one-line status of the task (``"update"``), ``None`` to keep the last one."""
    unit: str = ""
    text: str = ""
    """The line of a ``"note"``."""
    data: dict[str, Any] = field(default_factory=dict)
    """The raw numbers behind ``info`` (e.g. an iteration's coverage and QD-score)."""


def json_safe(obj: Any) -> Any:
    """``obj`` with non-finite floats as None and numpy values as plain ones (strict JSON)."""
    import math

    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "tolist"):
        return json_safe(obj.tolist())
    if hasattr(obj, "item"):
        return json_safe(obj.item())
    return obj


def json_text(obj: Any) -> str:
    """``obj`` as the JSON object a command's ``--json`` prints (:func:`json_safe`, sorted
    keys, indented)."""
    import json

    return json.dumps(json_safe(obj), indent=2, sort_keys=True, allow_nan=False)


Progress = Callable[[JobEvent], None]
"""What the ``progress`` hook of a job is: a callable taking each :class:`JobEvent`."""


class _Report:
    """The ``progress`` and ``should_stop`` hooks of one job, never ``None``."""

    def __init__(self, progress: Progress | None, should_stop: Callable[[], bool] | None):
        self._fn = progress
        self._stop = should_stop

    def __call__(self, kind: str, task: str = "", **kw: Any) -> None:
        if self._fn is not None:
            self._fn(JobEvent(kind, task, **kw))

    def note(self, text: str) -> None:
        self("note", text=text)

    def stop(self) -> bool:
        return bool(self._stop()) if self._stop is not None else False


COMPILE_SECONDS = 60
"""About how long a first run compiles the kernels (52-56 s in one process on a Xeon;
docs/performance.md, "Compilation and the numba cache")."""


def compile_message() -> str | None:
    """On a first run (no cached kernels of the package), the line saying the kernels are
    being compiled; ``None`` when they are cached."""
    from ucmesl_cli._jit import kernels_cached

    if kernels_cached():
        return None
    return (f"compiling kernels (first run, about {COMPILE_SECONDS} s; later runs load "
            "them from the cache)...")


def _compile_note(report: _Report) -> None:
    text = compile_message()
    if text is not None:
        report.note(text)


def _with_seed(cfg: Config, seed: int | None) -> Config:
    return cfg if seed is None else dataclasses.replace(cfg, seed=seed)


def _config(cfg: Config | str | None, config: Path | None, default: str = "paper") -> Config:
    """``cfg`` itself, or the preset named ``cfg`` (``default`` for ``None``) with the TOML
    file ``config`` over it."""
    if isinstance(cfg, Config):
        if config is not None:
            raise UcmeslError("pass a Config or a --config file, not both")
        return cfg
    return resolve_config(cfg, config, default)


def _check_resume(output: Path, stored: Config, cfg: Config | str | None,
                  config: Path | None, seed: int | None) -> None:
    """Refuse a resume whose options differ from the stored run's (see
    :func:`~ucmesl_cli.experiments.checks.check_resume_options`); a whole ``Config`` must be
    the stored one."""
    if isinstance(cfg, Config):
        check_resume_options(output, stored, None, None, cfg.seed if seed is None else seed)
        config_difference(output, stored, cfg, "the Config given")
    else:
        check_resume_options(output, stored, cfg, config, seed)


def _check_grid(cfg: Config, grid: Sequence[int]) -> None:
    if tuple(cfg.descriptor.grid) != tuple(grid):
        raise UcmeslError(f"the config's descriptor grid {tuple(cfg.descriptor.grid)} is not "
                          f"the archive's {tuple(grid)}")


# -- evolve and normalize --------------------------------------------------------------------

MODES = ("map-elites", "single")
"""``mode`` of :func:`evolve`: MAP-Elites, or the single-policy NEAT baseline."""
NORM_PAPER = "paper"
"""``norm="paper"``: the published App. A.1 percentiles instead of a pilot in this simulator."""
PAPER_SOURCE = "App. A.1 defaults"
SPREAD_TOLERANCE = 1e-6
"""A pilot p99 - p1 below this fraction of the App. A.1 range counts as no spread."""


class PilotStopped(Exception):
    """``should_stop`` turned true during the pilot episodes."""


def _ranges(norm: dict[str, Any]) -> np.ndarray:
    import numpy as np

    return np.array([norm["rho"], norm["eta"], norm["kappa"]], dtype=np.float64)


def _paper_norm(cfg: Config) -> dict[str, Any]:
    from ucmesl_cli.mission.metrics import descriptor_ranges
    from ucmesl_cli.storage.archive_file import normalization_dict

    return normalization_dict(descriptor_ranges(cfg.descriptor)) | {"source": PAPER_SOURCE}


def _norm_from_option(norm: str, cfg: Config) -> dict[str, Any]:
    from ucmesl_cli.storage.archive_file import load_normalization

    if norm == NORM_PAPER:
        return _paper_norm(cfg)
    return load_normalization(Path(norm)).as_dict() | {"source": norm}


def _check_resume_norm(output: Path, stored: dict[str, Any], given: dict[str, Any],
                       option: str) -> None:
    import numpy as np

    for name in ("rho", "eta", "kappa"):
        if not np.allclose(stored[name], given[name], rtol=1e-12, atol=0.0):
            raise UcmeslError(
                f"{output} was started with the normalisation from "
                f"{stored.get('source', 'unknown')!r} ({name} {stored[name]}); --norm {option} "
                f"gives {name} {given[name]} and cannot change a run being resumed")


def pilot_percentiles(cfg: Config, executor: Executor, episodes: int, *,
                      progress: Progress | None = None,
                      should_stop: Callable[[], bool] | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """App. A.1: ``episodes`` uniform-random-policy episodes -> descriptor p1/p99.

    A descriptor that shows no spread over the pilot (e.g. no hazard was ever reached) keeps
    its App. A.1 range, with a note. ``should_stop`` is polled between batches; when it
    turns true the pilot is abandoned with :class:`PilotStopped`.

    Returns:
        (3, 2) percentiles of raw rho, eta, kappa, and the (episodes, 3) raw samples.
    """
    from ucmesl_cli.mission.metrics import descriptor_ranges
    from ucmesl_cli.qd.descriptors import percentile_ranges
    from ucmesl_cli.qd.evaluator import pilot_descriptors

    report = _Report(progress, should_stop)
    report("open", "pilot")
    try:
        report("start", "pilot episodes", total=episodes)

        def done(count: int) -> None:
            report("update", "pilot episodes", completed=count)
            if should_stop is not None and should_stop() and count < episodes:
                raise PilotStopped

        raw = pilot_descriptors(cfg, seed=cfg.seed, episodes=episodes, executor=executor,
                                progress=done)
    finally:
        report("close")
    pct = percentile_ranges(raw)  # (3, 2)
    paper = descriptor_ranges(cfg.descriptor)
    # "No spread" includes round-off: a p99 of 1e-10 over p1 = 0 is no range to bin into.
    degenerate = ~(pct[:, 1] - pct[:, 0] > SPREAD_TOLERANCE * (paper[:, 1] - paper[:, 0]))
    if degenerate.any():
        names = [n for n, d in zip(("rho", "eta", "kappa"), degenerate, strict=True) if d]
        report.note(f"note: no spread in {', '.join(names)} over {episodes} pilot "
                    "episodes; keeping the App. A.1 range for it")
        pct[degenerate] = paper[degenerate]
    return pct, raw


@dataclass(frozen=True)
class NormalizeResult:
    """What :func:`normalize` wrote: the (3, 2) p1/p99 of rho, eta, kappa."""

    output: Path
    episodes: int
    percentiles: np.ndarray


def normalize(cfg: Config | str | None, output: Path, *, config: Path | None = None,
              seed: int | None = None, episodes: int | None = None, workers: int | None = None,
              backend: str | None = None, force: bool = False,
              progress: Progress | None = None) -> NormalizeResult:
    """App. A.1 pilot episodes of uniform random policies -> a normalisation file.

    ``cfg`` is a ``Config`` or a preset name (``None``: ``paper``) with the TOML file
    ``config`` over it; ``episodes`` defaults to ``descriptor.pilot_episodes``.
    """
    from ucmesl_cli.parallel.executors import make_executor
    from ucmesl_cli.storage.archive_file import save_normalization
    from ucmesl_cli.storage.lock import output_lock

    output = Path(output)
    check_run_options(backend=backend)
    check_h5_output(output)
    with output_lock(output):
        check_output(output, force)
        run_cfg = _with_seed(_config(cfg, config), seed)
        n = run_cfg.descriptor.pilot_episodes if episodes is None else episodes
        check_positive(n, "--episodes")
        be = backend or run_cfg.compute.backend
        nw = run_cfg.compute.workers if workers is None else workers
        with make_executor(be, nw) as executor:
            pct, raw = pilot_percentiles(run_cfg, executor, n, progress=progress)
        save_normalization(output, pct, run_cfg.to_json(), n, samples=raw)
    return NormalizeResult(output=output, episodes=n, percentiles=pct)


@dataclass(frozen=True)
class EvolveResult:
    """What :func:`evolve` did.

    ``summary`` is the loop's last state (``iteration``, ``coverage``, ``qd_score``,
    ``max_q``, ...) with ``output``, ``target_iterations``, ``interrupted``, ``mode`` and
    ``backend``; it is empty when nothing ran (``already_complete``, ``stopped_in_pilot``).
    """

    output: Path
    mode: str
    iteration: int
    target_iterations: int
    already_complete: bool = False
    interrupted: bool = False
    stopped_in_pilot: bool = False
    summary: dict[str, Any] = field(default_factory=dict)


def evolve(cfg: Config | str | None, output: Path, *, config: Path | None = None,
           seed: int | None = None, resume: bool = False, iters: int | None = None,
           checkpoint_every: int | None = None, workers: int | None = None,
           backend: str | None = None, ray_address: str | None = None,
           mode: str = "map-elites", norm: str | None = None,
           progress: Progress | None = None,
           should_stop: Callable[[], bool] | None = None) -> EvolveResult:
    """MAP-Elites + NEAT skill discovery (Alg. 1) into the archive file ``output``.

    ``cfg`` is a ``Config`` or a preset name (``None``: ``paper``) with the TOML file
    ``config`` and ``seed`` over it. ``resume`` continues the file's last checkpoint (the
    options given must be the ones it was started with; a missing file starts a new run);
    ``iters`` is the total number of iterations (default ``map_elites.iterations``).
    ``norm`` is a normalisation file or ``"paper"``; by default pilot episodes of random
    policies run first and their percentiles are stored in the archive. Stopped through
    ``should_stop``, the last iteration is checkpointed (``interrupted``); stopped during
    the pilot nothing is written (``stopped_in_pilot``).
    """
    from ucmesl_cli.layout import OBS_DIM
    from ucmesl_cli.parallel.executors import make_executor
    from ucmesl_cli.qd.evaluator import GenomeEvaluator
    from ucmesl_cli.qd.map_elites import MapElites
    from ucmesl_cli.storage.archive_file import load_archive, normalization_dict, save_archive
    from ucmesl_cli.storage.elites import EliteGrid
    from ucmesl_cli.storage.lock import output_lock

    output = Path(output)
    report = _Report(progress, should_stop)
    if mode not in MODES:
        raise UcmeslError(f"unknown --mode {mode!r}; choose one of {', '.join(MODES)}")
    check_run_options(backend=backend, iters=iters)
    if checkpoint_every is not None:
        check_positive(checkpoint_every, "--checkpoint-every")
    check_run_options(workers=workers, ray_address=ray_address, backend=backend)

    check_h5_output(output)
    with output_lock(output):  # one writer; also checks the folder is writable
        if resume and not output.exists():
            report.note(f"note: {output} does not exist yet; starting a new run in it")
            resume = False
        normalization: dict[str, Any] | None
        if resume:
            data = load_archive(output)
            run_cfg = config_from_json(data.config_json)
            _check_resume(output, run_cfg, cfg, config, seed)
            if data.loop_state.get("mode", "map-elites") != mode:
                raise UcmeslError(f"{output} holds a {data.loop_state.get('mode')!r} run, "
                                  f"not {mode!r}")
            normalization = data.normalization
            if norm is not None:
                _check_resume_norm(output, normalization, _norm_from_option(norm, run_cfg),
                                   norm)
            state = MapElites.state_from(data.loop_state, data.history)
            archive: EliteGrid | None = data.elite_grid
        else:
            check_output(output, hint="pass --resume to continue it, or choose another -o")
            run_cfg = _with_seed(_config(cfg, config), seed)
            normalization = None if norm is None else _norm_from_option(norm, run_cfg)
            state, archive = None, None
        seed = run_cfg.seed
        total = run_cfg.map_elites.iterations if iters is None else iters
        if resume and total < state.iteration:
            raise UcmeslError(f"--iters {total} is below the {state.iteration} iterations "
                              f"already in {output}")
        if resume and state.iteration == total:
            # Nothing to run: the file is left as it is (a rewrite would change what later
            # stages recorded of it, e.g. an ablation's archive digest).
            return EvolveResult(output=output, mode=mode, iteration=state.iteration,
                                target_iterations=total, already_complete=True)
        every = checkpoint_every or run_cfg.map_elites.checkpoint_every
        be = backend or run_cfg.compute.backend
        nw = run_cfg.compute.workers if workers is None else workers

        cfg_json = run_cfg.to_json()
        _compile_note(report)

        with make_executor(be, nw, ray_address) as executor:
            if normalization is None:
                n = run_cfg.descriptor.pilot_episodes
                report.note(f"normalisation: {n} pilot episodes of uniform random policies "
                            "(App. A.1) in this simulator; `--norm paper` would use the "
                            "published percentiles")
                try:
                    pct, _ = pilot_percentiles(run_cfg, executor, n, progress=progress,
                                               should_stop=report.stop)
                except PilotStopped:
                    report.note(f"stopped during the pilot episodes; nothing written to "
                                f"{output}")
                    return EvolveResult(output=output, mode=mode, iteration=0,
                                        target_iterations=total, interrupted=True,
                                        stopped_in_pilot=True)
                normalization = normalization_dict(pct) | {
                    "source": f"pilot: {n} random-policy episodes, seed {run_cfg.seed}",
                    "episodes": n}
                report.note("normalisation p1/p99: " + ", ".join(
                    f"{k} [{lo:.4g}, {hi:.4g}]" for k, (lo, hi) in zip(
                        ("rho", "eta", "kappa"), pct, strict=True)) + f" -> stored in {output}")

            def checkpoint(loop) -> None:
                ls = loop.loop_state() | {"target_iterations": total}
                save_archive(output, loop.archive, cfg_json, normalization, loop.state.history,
                             ls)

            evaluator = GenomeEvaluator(run_cfg, seed=seed, ranges=_ranges(normalization),
                                        executor=executor)
            loop = MapElites(run_cfg, evaluator, n_in=OBS_DIM, seed=seed, mode=mode,
                             archive=archive, state=state)
            start_steps, t0 = loop.state.robot_steps, time.perf_counter()
            report("open", "evolve")
            try:
                report("start", "evolve", total=total, completed=loop.state.iteration,
                       info="")

                def on_iteration(s: dict[str, Any]) -> None:
                    rate = (s["robot_steps"] - start_steps) / max(time.perf_counter() - t0, 1e-9)
                    report("update", "evolve", completed=s["iteration"], data=s, info=(
                        f"cov {s['coverage']:.1%}  QD {s['qd_score']:.1f}  "
                        f"best Q {s['max_q']:.2f}  {rate:,.0f} robot-steps/s"))

                summary = loop.run(total, on_iteration=on_iteration, checkpoint=checkpoint,
                                   checkpoint_every=every, should_stop=report.stop)
            finally:
                report("close")
    stopped = report.stop()
    summary = summary | {"output": str(output), "target_iterations": total,
                         "interrupted": stopped, "mode": mode, "backend": be}
    return EvolveResult(output=output, mode=mode, iteration=summary["iteration"],
                        target_iterations=total, interrupted=stopped, summary=summary)


# -- train-selector and train-baseline ------------------------------------------------------

@dataclass(frozen=True)
class TrainResult:
    """What :func:`train_selector` or :func:`train_baseline` did: ``summary`` holds the
    trained steps, the target, the last mean reward and victims, timings, ``interrupted``
    (empty when ``already_complete``)."""

    output: Path
    steps: int
    target_steps: int
    already_complete: bool = False
    interrupted: bool = False
    summary: dict[str, Any] = field(default_factory=dict)


def train_selector(archive: Path, cfg: Config | str | None = None, *,
                   config: Path | None = None, steps: int | None = None,
                   seed: int | None = None, resume: bool = False, force: bool = False,
                   progress: Progress | None = None,
                   should_stop: Callable[[], bool] | None = None) -> TrainResult:
    """Train the learned selector (MaskablePPO over the archive's frozen elites, Sec. 5.4.3)
    into the archive file ``archive``.

    Without ``cfg`` and ``config`` the archive's own config is used. Checkpoints and the
    result are written into the archive; ``resume`` continues the stored selector (and
    starts one if there is none), ``force`` replaces it; ``steps`` is the total number of
    environment steps (default ``selector.total_steps``), rounded up to whole rollouts.
    """
    from ucmesl_cli.selectors.learned import parameter_count
    from ucmesl_cli.selectors.training import train_selector as train
    from ucmesl_cli.storage.archive_file import load_archive
    from ucmesl_cli.storage.lock import output_lock
    from ucmesl_cli.storage.selector_file import load_selector, read_selector, write_selector

    archive = Path(archive)
    report = _Report(progress, should_stop)
    if steps is not None and steps < 1:
        raise UcmeslError(f"--steps must be >= 1, got {steps}")
    if resume and force:
        raise UcmeslError("--resume and --force exclude each other")
    with output_lock(archive):  # one writer; also checks the folder is writable
        data = load_archive(archive)
        if len(data.elite_grid) == 0:
            raise UcmeslError(f"{archive} holds no elites to select from")
        existing = read_selector(archive)
        previous = None
        if resume and existing is None:
            report.note(f"note: {archive} holds no selector yet; starting a new training")
            resume = False
        if resume:
            previous = load_selector(archive, data)  # refuses a stale selector
            run_cfg = config_from_json(previous.config_json)
            _check_resume(archive, run_cfg, cfg, config, seed)
            seed = previous.seed
            total = previous.target_steps if steps is None else steps
            if total < previous.trained_steps:
                raise UcmeslError(f"--steps {total} is below the {previous.trained_steps} "
                                  f"steps already trained in {archive}")
            if previous.trained_steps >= total:
                # Nothing to train: the archive is left as it is.
                return TrainResult(output=archive, steps=previous.trained_steps,
                                   target_steps=total, already_complete=True)
        else:
            if existing is not None and not force:
                raise UcmeslError(f"{archive} already holds a selector trained for "
                                  f"{existing.trained_steps} steps (pass --resume to continue "
                                  "it or --force to replace it)")
            run_cfg = _with_seed(_config(cfg, config) if cfg is not None or config is not None
                                 else config_from_json(data.config_json), seed)
            seed = run_cfg.seed
            total = run_cfg.selector.total_steps if steps is None else steps
        _check_grid(run_cfg, data.elite_grid.grid)

        k = len(data.elite_grid)
        last: dict[str, Any] = {"mean_reward": float("nan"), "mean_victims": float("nan"),
                                "episodes": 0, "steps_per_s": float("nan"),
                                "control_steps_per_s": float("nan")}
        report("open", "train-selector")
        try:
            report("start", "train-selector", total=total,
                   completed=previous.trained_steps if previous else 0, info="")

            def on_progress(info: dict[str, Any]) -> None:
                last.update(info)
                report("update", "train-selector", completed=min(info["steps"], total),
                       data=info, info=(
                           f"reward {_fmt(info['mean_reward'], '.2f')}  victims "
                           f"{_fmt(info['mean_victims'], '.2f')}  episodes "
                           f"{info['episodes']}  {info['steps_per_s']:.1f} steps/s"))

            model = train(run_cfg, data, steps=total, seed=seed, previous=previous,
                          checkpoint=lambda m: write_selector(archive, m),
                          on_progress=on_progress, should_stop=report.stop)
        finally:
            report("close")
    stopped = report.stop()
    summary = {"archive": str(archive), "steps": model.trained_steps, "target_steps": total,
               "k": k, "parameters": parameter_count(k, tuple(run_cfg.selector.hidden)),
               "episodes": last["episodes"], "mean_reward": last["mean_reward"],
               "mean_victims": last["mean_victims"], "wall_time": model.extra["wall_time"],
               "steps_per_s": model.extra["steps_per_s"],
               "control_steps": model.extra["control_steps"],
               "interrupted": stopped, "resumed": previous is not None}
    return TrainResult(output=archive, steps=model.trained_steps, target_steps=total,
                       interrupted=stopped, summary=summary)


def _fmt(x: float | None, spec: str) -> str:
    """``x`` formatted with ``spec``, or ``-`` for a missing or non-finite value."""
    import math

    return "-" if x is None or not math.isfinite(x) else format(x, spec)


ALGOS = ("ppo", "sac")
"""The end-to-end RL baselines of :func:`train_baseline`."""


def train_baseline(algo: str, output: Path, cfg: Config | str | None = None, *,
                   config: Path | None = None, steps: int | None = None,
                   seed: int | None = None, resume: bool = False, envs: int | None = None,
                   force: bool = False, export_sb3: Path | None = None,
                   from_sb3: Path | None = None, trust: bool = False,
                   progress: Progress | None = None,
                   should_stop: Callable[[], bool] | None = None) -> TrainResult:
    """Train an end-to-end PPO or SAC policy on o_t with the Eq. 1-6 reward (Sec. 7.4) into
    the policy file ``output`` (.h5).

    ``resume`` continues the run in ``output`` (with its own settings: ``cfg``, ``config``
    and ``seed`` must then be left out); ``steps`` is the total budget (default the
    preset's); ``export_sb3`` also writes Stable-Baselines3's zip; ``from_sb3`` starts from
    the weights of one, which needs ``trust`` (its pickles can run code).
    """
    from ucmesl_cli.storage.lock import output_lock
    from ucmesl_cli.storage.policy_file import load_policy_file

    output = Path(output)
    report = _Report(progress, should_stop)
    if algo not in ALGOS:
        raise UcmeslError(f"unknown algorithm {algo!r}; choose one of {', '.join(ALGOS)}")
    if steps is not None:
        check_positive(steps, "--steps")
    if envs is not None:
        check_positive(envs, "--envs")
    if output.suffix.lower() == ".zip":
        raise UcmeslError(f"-o {output}: policy files are .h5 (no pickles); write an SB3 zip "
                          "with --export-sb3")
    if from_sb3 is not None and resume:
        raise UcmeslError("--from-sb3 starts a new run; it cannot be combined with --resume")
    if from_sb3 is not None and not trust:
        raise UcmeslError(f"{from_sb3}: a Stable-Baselines3 zip holds Python pickles, and "
                          "loading one can run arbitrary code; pass --trust only for a file "
                          "you made yourself or fully trust")
    if from_sb3 is not None and not Path(from_sb3).is_file():
        raise UcmeslError(f"{from_sb3}: no such file")
    check_h5_output(output)
    with output_lock(output), ExitStack() as export_lock:  # one writer; the folder writable
        if export_sb3 is not None:  # the zip's folder may be another one
            export_sb3 = Path(export_sb3)
            export_lock.enter_context(output_lock(export_sb3))
        stored_target = None
        if resume:
            if not output.exists():
                raise UcmeslError(f"nothing to resume: {output} does not exist")
            for flag, value in (("--config", config), ("--seed", seed), ("--preset", cfg)):
                if value is not None:
                    raise UcmeslError(f"{flag} cannot change a run being resumed: {output} "
                                      "keeps the settings it was started with")
            # Read (and so check) the file before anything is shown: its budget is the bar's.
            stored = load_policy_file(output)
            if stored.algo != algo:
                raise UcmeslError(f"{output} holds a {stored.algo} policy, not {algo}")
            run_cfg = config_from_json(stored.config_json)
            stored_target = stored.target_steps
        else:
            check_output(output, force, hint="pass --force to overwrite, or --resume to "
                         "continue")
            run_cfg = _with_seed(_config(cfg, config), seed)
        if export_sb3 is not None:
            check_output(export_sb3, True, suffixes=(".zip",))
        if export_sb3 is not None and export_sb3.resolve() == output.resolve():
            raise UcmeslError("--export-sb3 must differ from -o")

        from ucmesl_cli.baselines.rl import budget, train  # torch and SB3 load only here

        total = (steps if steps is not None else stored_target if stored_target
                 else budget(algo, run_cfg))
        report("open", algo)
        try:
            report("start", algo, total=total, info="")

            def on_progress(s: dict[str, Any]) -> None:
                report("update", algo, completed=s["timesteps"], data=s, info=(
                    f"reward {_fmt(s['mean_reward'], '.2f')}  victims "
                    f"{_fmt(s['mean_victims'], '.2f')}  {s['episodes']} episodes  "
                    f"{s['steps_per_s']:,.1f} steps/s"))

            summary = train(algo, run_cfg, output=output, steps=steps, n_envs=envs,
                            resume=resume, from_sb3=None if from_sb3 is None else str(from_sb3),
                            trust=trust, export_sb3=export_sb3, on_progress=on_progress,
                            should_stop=report.stop)
            report("update", algo, total=summary["target_steps"],
                   completed=summary["timesteps"])
        finally:
            report("close")
    return TrainResult(output=output, steps=summary["timesteps"],
                       target_steps=summary["target_steps"],
                       interrupted=bool(summary["interrupted"]), summary=summary)


# -- evaluate and ablate ---------------------------------------------------------------------

@dataclass(frozen=True)
class EvaluateResult:
    """What :func:`evaluate` did: the plan, the results file's ``meta`` and per-episode
    ``rows`` (what the tables are made of), and the file written (``None``: nothing was).

    ``already_complete``: the output held this evaluation, complete, and nothing ran;
    ``complete`` is false when the run was stopped (the rows so far are in the file)."""

    plan: EvaluationPlan
    meta: dict[str, Any]
    rows: dict[str, Any]
    output: Path | None
    levels: list[str]
    total: int
    complete: bool = True
    already_complete: bool = False

    @property
    def episodes(self) -> int:
        """The number of episodes the rows hold."""
        return len(self.rows["method"])


def evaluate(output: Path, *, archive: Path = Path("skills.h5"), single: Path | None = None,
             ppo: Path | None = None, sac: Path | None = None,
             methods: Sequence[str] | None = None, families: Sequence[str] | None = None,
             degradation: str | None = None, seeds: int | None = None, seed_offset: int = 0,
             cfg: Config | str | None = None, config: Path | None = None,
             backend: str | None = None, workers: int | None = None, trace: bool = False,
             force: bool = False, progress: Progress | None = None,
             should_stop: Callable[[], bool] | None = None) -> EvaluateResult:
    """Every method on the same evaluation scenarios (Tables 1-2, Sec. 7.6-7.7) into the
    results file ``output``.

    The model files are ``archive`` (the MAP-Elites skills), ``single`` (Single NEAT),
    ``ppo`` and ``sac`` (policy files); ``methods`` defaults to all, those without a model
    file listed as missing. ``degradation`` is a level or ``"all"`` (which adds Table 2),
    default ``evaluation.degradation``; ``seeds`` scenarios per family and level (default
    ``evaluation.seeds``). Without ``cfg`` and ``config`` the preset is the one the archive
    was evolved with. An unfinished output of the same evaluation is continued; ``force``
    overwrites any other file.
    """
    from ucmesl_cli.experiments.evaluate import (
        EvaluationPlan,
        EvaluationRun,
        check_selection,
        previous_run,
        results_meta,
        resume_problem,
        run_evaluation,
    )
    from ucmesl_cli.experiments.methods import METHODS, resolve_methods
    from ucmesl_cli.parallel.executors import make_executor
    from ucmesl_cli.storage.hdf5 import ArchiveError
    from ucmesl_cli.storage.lock import output_lock
    from ucmesl_cli.storage.policy_file import is_zip
    from ucmesl_cli.storage.results_file import load_results, save_results

    output, archive = Path(output), Path(archive)
    single, ppo, sac = (None if m is None else Path(m) for m in (single, ppo, sac))
    report = _Report(progress, should_stop)
    check_run_options(backend=backend, workers=workers, seed_offset=seed_offset)
    fams = check_selection(list(families) if families else list(FAMILIES), FAMILIES, "family")
    method_list = None if methods is None else check_selection(list(methods), tuple(METHODS),
                                                               "method")
    if degradation is not None and degradation != "all":
        check_selection([degradation], (*DEGRADATION_LEVELS, "all"), "degradation level")
    check_h5_output(output)
    with output_lock(output):  # one writer; also checks the folder is writable
        for option, model in (("--ppo", ppo), ("--sac", sac)):
            if model is not None and is_zip(model):
                raise UcmeslError(f"{option} {model}: evaluate reads ucmesl's own .h5 policy "
                                  "files, not a Stable-Baselines3 zip (its pickles can run "
                                  f"code); make one with `ucmesl train-baseline {option[2:]} "
                                  f"--from-sb3 {model} --trust`")
        for model in (archive, single, ppo, sac):
            if (model is not None and output.exists() and Path(model).exists()
                    and output.samefile(model)):
                raise UcmeslError(f"-o {output} is the model file {model}; choose another "
                                  "output")
        earlier = None
        if output.exists() and not output.is_dir() and not force:
            try:
                earlier = load_results(output)
            except ArchiveError:
                earlier = None
            if earlier is not None and earlier.meta.get("kind") is not None:
                earlier = None  # another command's output (ablate)
        if earlier is None:
            check_output(output, force, hint="pass --force to overwrite; an unfinished "
                         "output of the same evaluation is continued")
        resolved = resolve_methods(method_list, {"archive": archive, "single": single,
                                                 "ppo": ppo, "sac": sac})
        if method_list is None and not resolved.models:
            # Without any model file only the model-free baseline would run, at the
            # config's full length: almost always a mistyped or missing --archive.
            raise UcmeslError(f"no model file found (no {archive}, and no --single, --ppo or "
                              "--sac): pass --archive FILE, or --methods frontier-pid to run "
                              "the baseline alone")

        source = resolved.models.get("archive") or resolved.models.get("single")
        if cfg is None and config is None and source is not None:
            cfg = config_from_json(source.config_json).preset
        run_cfg = _config(cfg, config)
        levels = (list(DEGRADATION_LEVELS) if degradation == "all"
                  else [degradation or run_cfg.evaluation.degradation])
        n = run_cfg.evaluation.seeds if seeds is None else check_positive(seeds, "--seeds")
        plan = EvaluationPlan(cfg=run_cfg, resolved=resolved, families=fams, levels=levels,
                              episodes=n, seed_offset=seed_offset, trace=trace)
        total = n * len(fams) * len(levels) * len(plan.methods)
        previous = None
        if earlier is not None:
            planned = results_meta(plan, EvaluationRun(rows={}))
            problem = resume_problem(
                earlier.meta, earlier.config_json, earlier.traces is not None, plan, planned,
                trace_keys=set(earlier.traces[0]) if earlier.traces else None)
            if problem:
                raise UcmeslError(f"output file exists: {output} ({problem}; pass --force to "
                                  "overwrite it, or choose another -o)")
            if earlier.meta.get("complete"):
                report.note(f"note: {output} already holds this evaluation, complete; "
                            "showing it (nothing run)")
                return EvaluateResult(plan=plan, meta=earlier.meta, rows=earlier.rows,
                                      output=output, levels=levels, total=total,
                                      already_complete=True)
            previous = previous_run(earlier.rows, earlier.traces)
            report.note(f"note: continuing {output}: {len(earlier)} finished episodes kept")
        for method, reason in resolved.missing.items():
            report.note(f"note: {method} not evaluated: {reason}")
        if {"ppo", "sac"} & set(resolved.methods):
            report.note("note: PPO/SAC act deterministically (the policy's mean action)")

        be = backend or run_cfg.compute.backend
        nw = run_cfg.compute.workers if workers is None else workers
        cfg_json = run_cfg.to_json()

        def checkpoint(partial: EvaluationRun) -> None:
            save_results(output, partial.rows, cfg_json, results_meta(plan, partial),
                         partial.traces)

        _compile_note(report)
        with make_executor(be, nw) as executor:
            report("open", "evaluate")
            try:
                report("start", "evaluate", total=total)
                run = run_evaluation(
                    plan, executor,
                    progress=lambda done: report("update", "evaluate", completed=done),
                    should_stop=report.stop, previous=previous, checkpoint=checkpoint)
            finally:
                report("close")
        written = len(run.rows["method"]) > 0
        if written:
            checkpoint(run)
    return EvaluateResult(plan=plan, meta=results_meta(plan, run), rows=run.rows,
                          output=output if written else None, levels=levels, total=total,
                          complete=bool(run.complete))


def _cached(output: Path, archive: Path, sha: str, cfg_json: str
            ) -> tuple[dict[str, Any], dict[str, Any], dict[str, SelectorModel]]:
    """Rows, meta and selectors of an earlier run into ``output``; a one-line error if the
    file is not one made from this archive with this config (the file is left alone)."""
    from ucmesl_cli.storage.ablation_file import load_ablation
    from ucmesl_cli.storage.hdf5 import ArchiveError

    if not output.exists():
        return {}, {}, {}
    if output.is_dir():
        raise UcmeslError(f"output path is a directory: {output}")
    if output.samefile(archive):
        raise UcmeslError(f"-o {output} is the archive; choose another output")
    try:
        data, selectors = load_ablation(output)
    except ArchiveError as exc:
        raise UcmeslError(f"-o {output} exists and is not an ablation output to resume "
                          f"({str(exc).split(': ', 1)[-1]}); choose another -o") from None
    made_from = data.meta.get("models", {}).get("archive", {}).get("sha256")
    if made_from != sha:
        raise UcmeslError(f"-o {output} was made with another archive than {archive}; "
                          "choose another -o")
    if data.config_json != cfg_json:
        raise UcmeslError(f"-o {output} was made with another config; run with the same "
                          "--preset/--config or choose another -o")
    return data.rows, data.meta, selectors


def _empty_rows() -> dict[str, Any]:
    import numpy as np

    from ucmesl_cli.storage.results_file import EPISODE_KEYS, SWITCHING_KEYS

    rows: dict[str, Any] = {k: np.zeros(0, dtype=object) for k in ("method", "family",
                                                                    "degradation")}
    rows.update({k: np.zeros(0, dtype=np.int64) for k in ("seed", "episode", "episode_seed")})
    rows.update({k: np.zeros(0) for k in (*EPISODE_KEYS, *SWITCHING_KEYS)})
    return rows


def _finished(rows: dict[str, Any], names: list[str], n: int) -> list[str]:
    """The variants of ``names`` whose ``n`` episodes are all in ``rows``."""
    return [v for v in names if int((rows["method"] == v).sum()) == n]


def _ablation_summary(rows: dict[str, Any], names: list[str], n: int, t_max: float
                      ) -> tuple[list[str], dict[str, Any]]:
    """The finished variants and the Table 3 summary of their rows (empty when none is)."""
    from ucmesl_cli.experiments import ablation as ab

    finished = _finished(rows, names, n)
    summary = ab.summarize_ablation(rows, t_max, names) if finished else {
        "results": [], "comparisons": []}
    return finished, summary


@dataclass(frozen=True)
class AblateResult:
    """What :func:`ablate` did: the Table 3 ``summary`` (``results``, ``comparisons``) of
    the finished variants, every row the output holds, and :meth:`report`, the ``--json``
    object of ``ucmesl ablate``. ``complete`` is false when stopped (the trained selectors
    and finished variants are kept in the file)."""

    output: Path
    variants: list[str]
    finished: list[str]
    family: str
    degradation: str
    episodes: int
    seed_offset: int
    t_max: float
    summary: dict[str, Any]
    rows: dict[str, Any]
    complete: bool
    selectors: dict[str, dict[str, str]]
    models: dict[str, Any]

    @classmethod
    def from_file(cls, path: str | Path) -> AblateResult:
        """What the ablation file ``path`` holds, as :func:`ablate` returns it (its
        :meth:`report` is what ``ucmesl ablate --json`` prints for the file)."""
        from ucmesl_cli.storage.ablation_file import load_ablation

        data, _ = load_ablation(path)
        meta, names = data.meta, list(data.meta["methods"])
        n = int(meta["episodes"])
        finished, summary = _ablation_summary(data.rows, names, n, float(meta["t_max"]))
        return cls(output=Path(path), variants=names, finished=finished,
                   family=meta["families"][0], degradation=meta["levels"][0], episodes=n,
                   seed_offset=meta["seed_offset"], t_max=meta["t_max"], summary=summary,
                   rows=data.rows, complete=meta["complete"], selectors=meta["selectors"],
                   models=meta["models"])

    def report(self) -> dict[str, Any]:
        """The JSON object ``ucmesl ablate --json`` prints."""
        from ucmesl_cli.experiments import ablation as ab
        from ucmesl_cli.experiments.evaluate import TEST_NAME

        return {**ab.as_variants(self.summary), "variants": self.variants,
                "family": self.family, "degradation": self.degradation,
                "episodes": self.episodes, "seed_offset": self.seed_offset,
                "t_max": self.t_max, "reference": ab.REFERENCE, "test": TEST_NAME,
                "selectors": self.selectors, "models": self.models,
                "complete": self.complete, "output": str(self.output)}


def ablate(archive: Path, output: Path, *, family: str = "rubble", degradation: str = "low",
           seeds: int | None = None, seed_offset: int = 0,
           variants: Sequence[str] | None = None, cfg: Config | str | None = None,
           config: Path | None = None, backend: str | None = None,
           workers: int | None = None, progress: Progress | None = None,
           should_stop: Callable[[], bool] | None = None) -> AblateResult:
    """Table 3 (Sec. 7.8): full UC-MESL (learned) against its ablations on one family and
    level, into the results file ``output``.

    ``variants`` beside full UC-MESL default to all of ``ABLATION_VARIANTS``. Variants whose
    inputs differ from full UC-MESL's get their own selector, trained with the same budget on
    the blanked inputs and cached in the output (with the process backend side by side, one
    per worker). Without ``cfg`` and ``config`` the preset is the one the archive was evolved
    with. An earlier output of the same job is resumed: its trained selectors and finished
    variants are reused.
    """
    import numpy as np

    from ucmesl_cli.experiments import ablation as ab
    from ucmesl_cli.experiments.evaluate import check_selection, previous_run, run_evaluation
    from ucmesl_cli.experiments.methods import MODEL_FILES, sha256_file
    from ucmesl_cli.parallel.executors import local_workers, make_executor
    from ucmesl_cli.storage.ablation_file import save_ablation
    from ucmesl_cli.storage.lock import output_lock

    archive, output = Path(archive), Path(output)
    report = _Report(progress, should_stop)
    check_run_options(backend=backend, workers=workers, seed_offset=seed_offset)
    check_family(family)
    check_level(degradation)
    names = (list(ab.VARIANTS) if variants is None else check_selection(
        [v.strip() for v in variants if v.strip()], tuple(ab.VARIANTS), "variant"))
    names = ab.with_reference(names)
    if not archive.exists():
        raise UcmeslError(f"no such file: {archive}")
    check_h5_output(output)
    with output_lock(output):  # one writer; also checks the folder is writable
        data = MODEL_FILES["archive"].load(archive)
        sha = sha256_file(archive)
        if cfg is None and config is None:
            cfg = config_from_json(data.config_json).preset
        run_cfg = _config(cfg, config)
        _check_grid(run_cfg, data.elite_grid.grid)
        n = run_cfg.evaluation.seeds if seeds is None else check_positive(seeds, "--seeds")
        cfg_json = run_cfg.to_json()
        old_rows, old_meta, cached = _cached(output, archive, sha, cfg_json)
        if not output.exists():
            parent = output.parent if str(output.parent) else Path(".")
            if not parent.is_dir():
                raise UcmeslError(f"output folder does not exist: {parent}")

        sources = ab.find_selectors(ab.needed_selectors(names), archive, data, run_cfg, cached)
        for s in sources.values():
            report.note(f"note: {s.note}")
        selectors: dict[str, SelectorModel] = {k: s.model for k, s in sources.items()
                                               if s.model is not None and not s.needs_training}
        identity = {"path": str(archive), "sha256": sha}

        def plan_of(which: list[str]):
            return ab.ablation_plan(run_cfg, data, identity, which, selectors, family=family,
                                    level=degradation, episodes=n, seed_offset=seed_offset)

        plan = plan_of(names)
        kept = old_rows if old_rows and len(old_rows["method"]) else _empty_rows()
        if len(kept["method"]):
            mismatch = ab.group_mismatch(old_meta, plan)
            if mismatch:  # its rows would be lost: refuse, leave the file alone
                raise UcmeslError(f"-o {output} {mismatch}; choose another -o")
        # A variant is one group of n episodes; fewer rows are a checkpoint of an unfinished
        # one.
        done = [v for v in names if int((kept["method"] == v).sum()) == n]
        if done:
            report.note(f"note: reusing the finished rows of {', '.join(done)} from {output}")
        partial = [v for v in names if v not in done and (kept["method"] == v).any()]
        if partial:
            report.note(f"note: continuing {', '.join(partial)} from the finished episodes in "
                        f"{output}")

        def cache_of() -> dict[str, SelectorModel]:
            # the output keeps the selectors it trained (never the archive's own)
            out = {k: m for k, m in cached.items() if k not in sources}
            out.update({k: m for k, m in selectors.items() if sources[k].origin != "archive"})
            return out

        def write(rows: dict[str, Any], complete: bool) -> None:
            # the file keeps every variant it holds, also those this run did not ask for
            present = set(rows["method"].tolist()) | set(names)
            held = [v for v in ab.VARIANTS if v in present]
            save_ablation(output, rows, cfg_json, ab.ablation_meta(plan, held, complete,
                                                                   sources), cache_of())

        todo = [v for v in names if v not in done]
        train = [s for s in sources.values() if s.needs_training
                 and any(ab.VARIANTS[v].selector == s.key for v in todo)]
        budget = run_cfg.selector.total_steps
        be = backend or run_cfg.compute.backend
        nw = run_cfg.compute.workers if workers is None else workers
        run = None
        report("open", "ablate")
        try:
            for s in train:
                report("start", f"selector {s.key}", total=budget, unit="steps",
                       completed=s.model.trained_steps if s.model is not None else 0)

            def checkpoint(key: str, model: SelectorModel) -> None:
                selectors[key] = model
                write(kept, False)

            # Each training runs on one core: with the process backend they run side by side.
            processes = local_workers(nw) if be == "process" else 1
            selectors.update(ab.train_variant_selectors(
                run_cfg, data, train, processes=processes, checkpoint=checkpoint,
                on_progress=lambda key, steps: report("update", f"selector {key}",
                                                      completed=min(steps, budget)),
                should_stop=report.stop))
            if not report.stop() and todo:
                plan = plan_of(todo)
                report("start", "ablate", total=n * len(todo), unit="episodes")
                earlier = {k: np.asarray(v)[np.isin(kept["method"], todo)]
                           for k, v in kept.items()}
                with make_executor(be, nw) as executor:
                    run = run_evaluation(
                        plan, executor,
                        progress=lambda d: report("update", "ablate", completed=d),
                        should_stop=report.stop, previous=previous_run(earlier, None),
                        checkpoint=lambda part: write(
                            ab.merge_rows(kept, part.rows, list(ab.VARIANTS)), False))
        finally:
            report("close")
        plan = plan_of(names)
        rows = ab.merge_rows(kept, run.rows, list(ab.VARIANTS)) if run is not None else kept
        finished = _finished(rows, names, n)
        complete = not report.stop() and set(finished) == set(names)
        if len(rows["method"]) or cache_of():
            write(rows, complete)
    finished, summary = _ablation_summary(rows, names, n, plan.t_max)
    return AblateResult(output=output, variants=names, finished=finished, family=family,
                        degradation=degradation, episodes=n, seed_offset=seed_offset,
                        t_max=plan.t_max, summary=summary, rows=rows, complete=complete,
                        selectors={k: {"origin": s.origin, "note": s.note}
                                   for k, s in sources.items()},
                        models={"archive": identity})


__all__ = ["ALGOS", "MODES", "NORM_PAPER", "AblateResult", "EvaluateResult", "EvolveResult",
           "JobEvent", "NormalizeResult", "PilotStopped", "Progress", "TrainResult", "ablate",
           "compile_message", "evaluate", "evolve", "json_safe", "json_text", "normalize",
           "pilot_percentiles", "train_baseline", "train_selector"]
