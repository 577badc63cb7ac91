"""NEAT genomes and their variation (Sec. 5.3, App. A.4)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class NeatConfig:
    """NEAT genomes and variation (Sec. 5.3, App. A.4)."""

    population: int = 80
    """Offspring per iteration N_p (Sec. 5.3, App. A.4)."""
    p_weight: float = 0.8
    """Weight mutation probability p_w (App. A.4)."""
    sigma_weight: float = 0.02
    """Weight mutation noise sigma_w (App. A.4)."""
    p_add_node: float = 0.03
    """Add-node probability (App. A.4)."""
    p_add_conn: float = 0.05
    """Add-connection probability (App. A.4)."""
    p_del_conn: float = 0.01
    """Delete-connection probability (App. A.4)."""
    p_crossover: float = 0.2
    """Crossover probability (App. A.4)."""
    init_weight_std: float = 0.2
    """Std of initial weights of the minimal genomes (ours; measured on o_t of 600 steps in
    each family: at 0.5, |omega| > 0.9 on 54% of steps and 44% of random genomes only spin
    or stand; at 0.2, 6% and 9%, and one sigma_w mutation moves an output's pre-activation
    by 12% of the spread between genomes instead of 4%; docs/deviations.md)."""
    init_connection_fraction: float = 1.0
    """Share of the input -> output connections each initial genome has, drawn at random per
    genome (App. A.4: 1, fully connected; the bias -> output connections are always there)."""
    activation: str = "tanh"
    """Hidden-node activation, "tanh" or "elu" (App. A.4, Sec. 5.1); outputs are always tanh."""
