"""CMA-ME on the weights of a fixed topology: an optional emitter beside NEAT variation.

``map_elites.emitter = "cma-me"`` replaces Alg. 1's uniform parent choice and NEAT mutation by
``map_elites.es_emitters`` improvement emitters (Fontaine et al. 2020, "Covariance Matrix
Adaptation for the Rapid Illumination of Behavior Space"): each is pyribs'
``EvolutionStrategyEmitter`` with the two-stage improvement ranker and a separable CMA-ES
(Ros & Hansen 2008; a diagonal covariance, since a full one over 266 weights costs 266^2 per
update and adapts slowly at these budgets), restarting from a random elite when no offspring
of a generation entered the archive. The genome is App. A.4's minimal topology, every input
and the bias connected to both outputs, with the weights the ES proposes; the search is over
those weights only (no hidden nodes). Offspring go into the same archive as NEAT's, by the
same Sec. 5.2.3 rule, and the emitters rank them by what the archive reported.

pyribs' emitters read their archive through a narrow interface (the solution and measure
shapes and dtypes, and ``sample_elites`` on a restart), which :class:`_WeightView` provides
over the run's :class:`~ucmesl_cli.qd.archive.SkillArchive`: its solutions are genomes, and a
restart draws an elite of the emitters' topology (the zero vector while there is none).

The emitters' whole state (mean, step size, paths, diagonal covariance, generators, restart
counters) is plain numbers, stored with the loop state, so a resumed run continues exactly.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from ucmesl_cli.skills.genome import Genome

if TYPE_CHECKING:
    from ucmesl_cli.config import Config
    from ucmesl_cli.qd.archive import SkillArchive

EMITTERS = ("neat", "cma-me")
"""Values of ``map_elites.emitter``."""


class _WeightView:
    """What a pyribs emitter reads of its archive, over a SkillArchive of genomes."""

    def __init__(self, archive: SkillArchive, template: Genome,
                 rng: np.random.Generator) -> None:
        self.archive = archive
        self.template = template
        self.rng = rng
        self.solution_dim = len(template.conns)
        self.measure_dim = 3
        self.dtypes = {"solution": np.float64, "objective": np.float64,
                       "measures": np.float64}

    def sample_elites(self, n: int) -> dict[str, np.ndarray]:
        """``n`` weight vectors of elites with the template's connections, uniformly (the
        zero vector if the archive holds none)."""
        inn = self.template.conns["innovation"]
        pool = [e.genome.conns["weight"] for e in self.archive.elites()
                if e.genome.n_hidden == 0 and len(e.genome.conns) == len(inn)
                and np.array_equal(e.genome.conns["innovation"], inn)
                and bool(np.all(e.genome.conns["enabled"]))]
        if not pool:
            return {"solution": np.zeros((n, len(inn)))}
        pick = self.rng.integers(len(pool), size=n)
        return {"solution": np.array([pool[i] for i in pick], dtype=np.float64)}


def _batches(total: int, k: int) -> list[int]:
    """``total`` offspring split over ``k`` emitters as evenly as possible."""
    base, extra = divmod(total, k)
    return [base + (1 if i < extra else 0) for i in range(k)]


class WeightEmitters:
    """``map_elites.es_emitters`` CMA-ME emitters over the weights of ``template``.

    Args:
        cfg: resolved config (``map_elites.es_*``, ``neat.population``).
        archive: the run's archive (offspring are ranked by what it reports).
        template: the fixed topology (``minimal_genome`` fully connected); its weights are
            replaced by each proposal.
        seed_sequence: the emitters' randomness (spawned per emitter).
    """

    def __init__(self, cfg: Config, archive: SkillArchive, template: Genome,
                 seed_sequence: np.random.SeedSequence) -> None:
        # Imported here: pyribs loads scikit-learn (see SkillArchive).
        from ribs.emitters import EvolutionStrategyEmitter

        me = cfg.map_elites
        if template.n_hidden or not np.all(template.conns["enabled"]):
            raise ValueError("the CMA-ME template must be a minimal genome, every "
                             "connection enabled")
        self.template = template.copy()
        view_seq, *emitter_seqs = seed_sequence.spawn(1 + me.es_emitters)
        self.view = _WeightView(archive, self.template, np.random.default_rng(view_seq))
        dim = len(template.conns)
        self.emitters = [
            EvolutionStrategyEmitter(self.view, x0=np.zeros(dim), sigma0=me.es_sigma0,
                                     ranker="2imp", es="sep_cma_es", batch_size=b,
                                     seed=sq)
            for b, sq in zip(_batches(cfg.neat.population, me.es_emitters), emitter_seqs,
                             strict=True)]
        self.depth = [0] * len(self.emitters)
        """ES updates of each emitter since its last restart (the offspring's generation)."""
        self._asked: list[np.ndarray] = []

    def ask(self) -> tuple[list[Genome], np.ndarray]:
        """This iteration's offspring and their generations (ES updates behind each)."""
        self._asked = [em.ask() for em in self.emitters]
        genomes, generation = [], []
        for k, w in enumerate(self._asked):
            for row in w:
                g = self.template.copy()
                g.conns["weight"] = row
                genomes.append(g)
                generation.append(self.depth[k] + 1.0)
        return genomes, np.asarray(generation, dtype=np.float64)

    def tell(self, quality: np.ndarray, descriptors: np.ndarray, status: np.ndarray,
             value: np.ndarray) -> None:
        """Rank the offspring of :meth:`ask` by the archive's ``status`` and ``value``."""
        start = 0
        for k, (em, w) in enumerate(zip(self.emitters, self._asked, strict=True)):
            rows = slice(start, start + len(w))
            start += len(w)
            restarts = em.restarts
            em.tell(w, quality[rows], descriptors[rows],
                    {"status": np.asarray(status[rows], dtype=np.int32),
                     "value": np.asarray(value[rows], dtype=np.float64)})
            self.depth[k] = 0 if em.restarts != restarts else self.depth[k] + 1
        self._asked = []

    # ------------------------------------------------------------------ persistence
    def state(self) -> dict[str, Any]:
        """Every number the emitters need to continue exactly (JSON-ready)."""
        out = []
        for em, depth in zip(self.emitters, self.depth, strict=True):
            opt = em._opt
            out.append({
                "mean": opt.mean.tolist(), "sigma": float(opt.sigma),
                "pc": opt.pc.tolist(), "ps": opt.ps.tolist(),
                "cov": opt.cov.cov.tolist(), "cov_updated_eval": int(opt.cov.updated_eval),
                "current_eval": int(opt.current_eval),
                "opt_rng": opt._rng.bit_generator.state,
                "ranker_rng": _rng_state(em._ranker),
                "itrs": int(em._itrs), "restarts": int(em._restarts), "depth": int(depth)})
        return {"emitters": out, "view_rng": self.view.rng.bit_generator.state}

    def load_state(self, state: dict[str, Any]) -> None:
        """Continue from :meth:`state` (of emitters built with the same config)."""
        rows = state["emitters"]
        if len(rows) != len(self.emitters):
            raise ValueError(f"the saved CMA-ME state has {len(rows)} emitters, the config "
                             f"{len(self.emitters)}")
        for k, (em, st) in enumerate(zip(self.emitters, rows, strict=True)):
            opt = em._opt
            opt.mean = np.asarray(st["mean"], dtype=np.float64)
            opt.sigma = float(st["sigma"])
            opt.pc = np.asarray(st["pc"], dtype=np.float64)
            opt.ps = np.asarray(st["ps"], dtype=np.float64)
            opt.cov.cov = np.asarray(st["cov"], dtype=np.float64)
            opt.cov.updated_eval = int(st["cov_updated_eval"])
            opt.current_eval = int(st["current_eval"])
            opt._rng.bit_generator.state = st["opt_rng"]
            _set_rng_state(em._ranker, st["ranker_rng"])
            em._itrs = int(st["itrs"])
            em._restarts = int(st["restarts"])
            self.depth[k] = int(st["depth"])
        self.view.rng.bit_generator.state = state["view_rng"]


def _rng_state(ranker: Any) -> dict[str, Any] | None:
    rng = getattr(ranker, "_rng", None)
    return None if rng is None else rng.bit_generator.state


def _set_rng_state(ranker: Any, state: dict[str, Any] | None) -> None:
    rng = getattr(ranker, "_rng", None)
    if rng is not None and state is not None:
        rng.bit_generator.state = state
