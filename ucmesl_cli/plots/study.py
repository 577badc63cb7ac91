"""The figures of a whole study, for ``ucmesl report``."""

from __future__ import annotations

from pathlib import Path

from ucmesl_cli.experiments.report import StudyFiles


def study_figures(study: StudyFiles, folder: Path) -> list[tuple[str, Path]]:
    """Every figure of a study's files drawn into ``folder``: results against degradation
    per results file (and Figure 1 of its first learned and rule episodes when it holds
    traces with the running skill), the ablation bars, each MAP-Elites archive and their
    growth, and the training histories. Returns (title, path) per figure."""
    from ucmesl_cli.experiments.ablation import LABELS
    from ucmesl_cli.plots.archive import render_archive, render_growth
    from ucmesl_cli.plots.results import render_ablation, render_results, render_training

    out: list[tuple[str, Path]] = []
    for p, data in study.results:
        out.append((f"Results against degradation ({p.name})",
                    render_results(data, folder / f"results-{p.stem}.png")))
        out += _skill_usage(p, data, folder)
    for p, data in study.ablation:
        out.append((f"Ablation ({p.name})",
                    render_ablation(data, folder / f"ablation-{p.stem}.png", labels=LABELS)))
    maps = [(p, d) for p, d in study.archives if d.loop_state.get("mode", "map-elites")
            == "map-elites"]
    for p, data in maps:
        out.append((f"Archive {p.name}", render_archive(data, folder / f"archive-{p.stem}.png")))
    if maps:
        out.append(("Archive growth (Sec. 7.10)",
                    render_growth([(p.stem, d) for p, d in maps], folder / "growth.png")))
    if study.training:
        out.append(("Training histories", render_training(study.training,
                                                          folder / "training.png")))
    return out


def _skill_usage(p: Path, data, folder: Path) -> list[tuple[str, Path]]:
    """Figure 1 of episode 0 of each switching selector in a traced results file (its first
    family, level low if it ran); nothing for a file without skill traces."""
    from ucmesl_cli.config import config_from_json
    from ucmesl_cli.errors import UcmeslError
    from ucmesl_cli.plots.skill_usage import render_skill_usage, results_episode

    if not data.traces or "elite" not in data.traces[0]:
        return []
    h_crit = config_from_json(data.config_json).selector.h_crit
    out = []
    for method in ("learned", "rule"):
        try:
            trace, confirmations, title = results_episode(data, p, method=method, episode=0)
        except UcmeslError:  # the file holds no such episode, or it did not switch
            continue
        out.append((f"Skill usage, Figure 1: {title}", render_skill_usage(
            trace, folder / f"skill-usage-{p.stem}-{method}.png", h_crit=h_crit,
            confirmations=confirmations, title=title)))
    return out
