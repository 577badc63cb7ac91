"""The evolution budget ``bench evolve`` projects: what each preset's evolution really runs."""

import dataclasses

from ucmesl_cli.config import load_config
from ucmesl_cli.experiments.bench import evolution_budget


def test_the_budget_counts_re_evaluated_elites():
    lab = load_config("lab")
    assert lab.map_elites.reevaluations > 0
    none = dataclasses.replace(lab, map_elites=dataclasses.replace(lab.map_elites,
                                                                   reevaluations=0))
    genomes = lab.neat.population + lab.map_elites.reevaluations
    assert evolution_budget(lab) * lab.neat.population == evolution_budget(none) * genomes


def test_the_budget_runs_the_skill_episodes_not_the_missions():
    """At lab, genomes are scored on 60 s episodes while missions last 600 s."""
    lab = load_config("lab")
    assert 0 < lab.map_elites.episode_t_max < lab.episode.t_max
    mission_length = dataclasses.replace(
        lab, map_elites=dataclasses.replace(lab.map_elites, episode_t_max=0.0))
    ratio = lab.episode.t_max / lab.map_elites.episode_t_max
    assert evolution_budget(mission_length) == round(evolution_budget(lab) * ratio)


def test_the_paper_budget_is_the_papers():
    """Sec. 7.3: 5,000 iterations of 80 genomes on 12 episodes of 6,000 steps."""
    paper = load_config("paper")
    assert paper.map_elites.reevaluations == 0 and paper.map_elites.episode_t_max == 0
    assert evolution_budget(paper) == (paper.map_elites.iterations * paper.neat.population
                                       * paper.map_elites.episodes_per_eval
                                       * paper.steps_per_episode)
