"""The learned selector's group of an archive file (``/selector``, archive format v2).

A trained selector (Sec. 5.4.3) only makes sense with the elites it was trained on, so it
travels in the same file as one shareable artifact. The group holds the policy MLP as named
weight datasets, its config as JSON, the ordered identities of the elites it chooses between
(cell and a hash of the genome), the training history, and for ``--resume`` the full
policy/value state and the Adam moments. There are no pickles: everything is a numeric
dataset or a JSON string attribute, and loading runs no code. The layout is documented in
``docs/archive-format.md`` ("The learned selector").

This module reads and writes the group itself (:func:`write_group`, :func:`read_group`,
:func:`selector_in`), for the archive file (whose every reader checks the group) and the
ablation file (which keeps the ablation's selectors); ``selector_file.py`` stores a selector
in, and loads it from, an archive file.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ucmesl_cli.storage.hdf5 import ArchiveError, attr_value, create_dataset

SELECTOR_GROUP = "selector"
"""The learned selector's group of an archive file."""
SELECTOR_LAYOUT = 1
"""Version of the ``/selector`` group's own layout (attribute ``layout``)."""

HISTORY_COLUMNS = ("steps", "episodes", "mean_reward", "mean_victims", "wall_time")
"""Columns of ``/selector/history``, one row per PPO rollout."""


@dataclass
class SelectorModel:
    """A learned selector as stored in an archive file."""

    weights: dict[str, np.ndarray]
    """The policy MLP: ``pi.<i>.weight`` (out, in), ``pi.<i>.bias``, ``head.weight``,
    ``head.bias``, in torch's (out, in) layout."""
    hidden: tuple[int, ...]
    """Hidden layer sizes."""
    config_json: str
    """The config the selector was trained with."""
    elite_ids: list[str]
    """Action k -> identity of the elite it runs (:func:`elite_ids`)."""
    trained_steps: int
    """Environment steps trained so far."""
    target_steps: int
    """Environment steps the training run aims at."""
    seed: int
    """Run seed of the training."""
    activation: str = "elu"
    """Hidden activation."""
    history: dict[str, np.ndarray] = field(default_factory=dict)
    """``HISTORY_COLUMNS`` -> (R,) per rollout."""
    policy_state: dict[str, np.ndarray] = field(default_factory=dict)
    """Full policy + value network state (for ``--resume``)."""
    optimizer_state: dict[str, np.ndarray] = field(default_factory=dict)
    """Adam moments, ``<param>/<name>`` -> array (for ``--resume``)."""
    optimizer_groups: str = "[]"
    """Adam parameter groups as JSON (for ``--resume``)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Further JSON-ready facts (wall time, env steps/s, ...)."""

    @property
    def k(self) -> int:
        """Number of actions (filled cells)."""
        return len(self.elite_ids)

    @property
    def complete(self) -> bool:
        """Training reached its target."""
        return self.trained_steps >= self.target_steps

    @property
    def elite_hash(self) -> str:
        """SHA-256 of the ordered elite identities."""
        return ids_hash(self.elite_ids)


def ids_hash(ids: Iterable[str]) -> str:
    """SHA-256 (hex) of the newline-joined identities."""
    return hashlib.sha256("\n".join(ids).encode()).hexdigest()


def write_group(g: h5py.Group, model: SelectorModel) -> None:
    g.attrs["layout"] = np.int64(SELECTOR_LAYOUT)
    g.attrs["kind"] = "mlp-softmax"
    g.attrs["hidden"] = np.asarray(model.hidden, dtype=np.int64)
    g.attrs["activation"] = model.activation
    g.attrs["config"] = model.config_json
    g.attrs["trained_steps"] = np.int64(model.trained_steps)
    g.attrs["target_steps"] = np.int64(model.target_steps)
    g.attrs["seed"] = np.int64(model.seed)
    g.attrs["elite_hash"] = model.elite_hash
    g.attrs["weight_names"] = json.dumps(list(model.weights))
    g.attrs["optimizer_groups"] = model.optimizer_groups
    g.attrs["extra"] = json.dumps(model.extra, sort_keys=True)
    create_dataset(g, "elite_ids", data=np.array([s.encode() for s in model.elite_ids], dtype="S"))
    for sub, arrays in (("weights", model.weights), ("history", model.history),
                        ("policy_state", model.policy_state),
                        ("optimizer_state", model.optimizer_state)):
        grp = g.create_group(sub)
        grp.attrs["names"] = json.dumps(list(arrays))
        for i, arr in enumerate(arrays.values()):
            # dataset names are positional: state-dict keys may contain '/' or '.'
            create_dataset(grp, f"{i:04d}", data=np.asarray(arr))


# ------------------------------------------------------------------------------- reading


def selector_in(h5: h5py.File, p: Path) -> SelectorModel | None:
    """The selector of the open archive ``h5`` (read from ``p``), or None if it has none.

    Every reader of an archive calls it (``archive_file.load_archive`` too), so a damaged
    group is refused the same way whether or not the command runs the selector.

    Raises:
        ArchiveError: one line, if the selector group is damaged.
    """
    if SELECTOR_GROUP not in h5:
        return None
    try:
        return read_group(h5[SELECTOR_GROUP], p)
    except ArchiveError:
        raise
    except (OSError, RuntimeError, KeyError, TypeError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ArchiveError(f"{p}: damaged /selector group ({first})") from None


def read_group(g: h5py.Group, p: Path) -> SelectorModel:
    layout = attr_value(g.attrs.get("layout"))
    if not isinstance(layout, int) or layout > SELECTOR_LAYOUT:
        raise ArchiveError(f"{p}: /selector layout {layout!r} is not one this ucmesl reads")

    def arrays(sub: str) -> dict[str, np.ndarray]:
        grp = g[sub]
        names = json.loads(attr_value(grp.attrs["names"]))
        return {name: grp[f"{i:04d}"][()] for i, name in enumerate(names)}

    ids = [s.decode() for s in g["elite_ids"][()].tolist()]
    hidden = tuple(int(x) for x in np.atleast_1d(attr_value(g.attrs["hidden"])))
    model = SelectorModel(
        weights=arrays("weights"), hidden=hidden, config_json=attr_value(g.attrs["config"]),
        elite_ids=ids, trained_steps=int(attr_value(g.attrs["trained_steps"])),
        target_steps=int(attr_value(g.attrs["target_steps"])),
        seed=int(attr_value(g.attrs["seed"])), activation=attr_value(g.attrs["activation"]),
        history=arrays("history"), policy_state=arrays("policy_state"),
        optimizer_state=arrays("optimizer_state"),
        optimizer_groups=attr_value(g.attrs["optimizer_groups"]),
        extra=json.loads(attr_value(g.attrs["extra"])))
    if attr_value(g.attrs.get("elite_hash")) != model.elite_hash:
        raise ArchiveError(f"{p}: /selector elite_hash does not match its elite_ids")
    _check_shapes(model, p)
    return model


def _check_shapes(model: SelectorModel, p: Path) -> None:
    """The weights form an MLP 8 -> hidden -> K."""
    from ucmesl_cli.layout import G_DIM

    sizes = (G_DIM, *model.hidden, model.k)
    names = [f"pi.{i}" for i in range(len(model.hidden))] + ["head"]
    for i, name in enumerate(names):
        w = model.weights.get(f"{name}.weight")
        b = model.weights.get(f"{name}.bias")
        want = (sizes[i + 1], sizes[i])
        if w is None or b is None or w.shape != want or b.shape != (want[0],):
            raise ArchiveError(f"{p}: /selector weights {name} should be {want} with bias "
                               f"({want[0]},)")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
            raise ArchiveError(f"{p}: /selector weights {name} hold non-finite values")


__all__ = ["HISTORY_COLUMNS", "SELECTOR_GROUP", "SELECTOR_LAYOUT", "SelectorModel", "ids_hash",
           "read_group", "selector_in", "write_group"]
