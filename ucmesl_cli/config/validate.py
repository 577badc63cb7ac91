"""The checks of a resolved config, across sections (one function: a check may compare
fields of two sections, and the first failing check is the one reported).
"""

from __future__ import annotations

from ucmesl_cli.config.errors import ConfigError
from ucmesl_cli.config.root import Config
from ucmesl_cli.config.sim import DEGRADATION_LEVELS, FAMILIES


def validate(cfg: Config) -> Config:
    """Raise ConfigError on impossible values; return ``cfg``."""
    checks = [
        (cfg.episode.dt > 0, "episode.dt must be > 0"),
        (cfg.episode.t_max >= cfg.episode.dt, "episode.t_max must be >= episode.dt"),
        (cfg.evaluation.t_max >= cfg.episode.dt, "evaluation.t_max must be >= episode.dt"),
        (cfg.episode.physics_substeps >= 1, "episode.physics_substeps must be >= 1"),
        (cfg.robot.v_max > 0 and cfg.robot.omega_max > 0, "robot limits must be > 0"),
        (cfg.lidar.n_rays >= 1, "lidar.n_rays must be >= 1"),
        (0 < cfg.lidar.fov <= 2 * 3.141592653589794, "lidar.fov must be in (0, 2 pi]"),
        (cfg.neat.population >= 1, "neat.population must be >= 1"),
        (cfg.map_elites.iterations >= 0, "map_elites.iterations must be >= 0"),
        (cfg.map_elites.episodes_per_eval >= 1, "map_elites.episodes_per_eval must be >= 1"),
        (cfg.descriptor.eta_mean in ("path", "time"),
         "descriptor.eta_mean must be 'path' or 'time'"),
        (cfg.selector.min_mean_speed >= 0, "selector.min_mean_speed must be >= 0"),
        (0.0 <= cfg.selector.max_stuck_rate <= 1.0, "selector.max_stuck_rate must be in [0, 1]"),
        (cfg.map_elites.reevaluations >= 0, "map_elites.reevaluations must be >= 0"),
        (cfg.map_elites.episode_t_max >= 0, "map_elites.episode_t_max must be >= 0"),
        (cfg.map_elites.emitter in ("neat", "cma-me"),
         "map_elites.emitter must be neat or cma-me"),
        (1 <= cfg.map_elites.es_emitters <= cfg.neat.population,
         "map_elites.es_emitters must be in [1, neat.population]"),
        (cfg.map_elites.es_sigma0 > 0, "map_elites.es_sigma0 must be > 0"),
        (0.0 < cfg.neat.init_connection_fraction <= 1.0,
         "neat.init_connection_fraction must be in (0, 1]"),
        (cfg.quality.near_miss_rearm >= 0, "quality.near_miss_rearm must be >= 0"),
        (cfg.map_elites.parent_selection in ("uniform", "quality"),
         "map_elites.parent_selection must be 'uniform' or 'quality'"),
        (cfg.map_elites.train_family in FAMILIES,
         f"map_elites.train_family must be one of {', '.join(FAMILIES)}"),
        (cfg.compute.batch >= 1, "compute.batch must be >= 1"),
        (cfg.compute.chunk >= 0, "compute.chunk must be >= 0 (0: compute.batch)"),
        (cfg.compute.workers >= 0, "compute.workers must be >= 0"),
        (cfg.compute.backend in ("serial", "process", "ray"),
         "compute.backend must be serial, process or ray"),
        (all(n >= 1 for n in cfg.descriptor.grid), "descriptor.grid entries must be >= 1"),
        (cfg.degradation.reference_level in DEGRADATION_LEVELS,
         "degradation.reference_level must be a level name"),
        (cfg.maps.resolution > 0, "maps.resolution must be > 0"),
        (cfg.quality.confirm_modalities >= 1, "quality.confirm_modalities must be >= 1"),
        (cfg.selector.dwell_time >= 0, "selector.dwell_time must be >= 0"),
        (cfg.selector.recovery_time >= 0, "selector.recovery_time must be >= 0"),
        (0.0 <= cfg.selector.p_stay < 1.0, "selector.p_stay must be in [0, 1)"),
        (cfg.selector.decision_period >= cfg.episode.dt,
         "selector.decision_period must be >= episode.dt"),
        (0.0 <= cfg.selector.mask_energy_quantile <= 1.0,
         "selector.mask_energy_quantile must be in [0, 1]"),
        (min(cfg.selector.n_envs, cfg.selector.n_steps, cfg.selector.batch_size,
             cfg.selector.n_epochs, cfg.selector.checkpoint_every) >= 1,
         "selector.n_envs, n_steps, batch_size, n_epochs and checkpoint_every must be >= 1"),
        (len(cfg.selector.hidden) >= 1 and all(h >= 1 for h in cfg.selector.hidden),
         "selector.hidden must be one or more positive layer sizes"),
        (len(cfg.selector.default_descriptor) == 3
         and all(0.0 <= x <= 1.0 for x in cfg.selector.default_descriptor),
         "selector.default_descriptor must be three values in [0, 1]"),
    ]
    bl = cfg.baselines
    for name in ("ppo_steps", "sac_steps", "n_envs", "ppo_n_steps", "ppo_batch_size",
                 "ppo_n_epochs", "sac_buffer_size", "sac_batch_size", "checkpoint_every"):
        checks.append((getattr(bl, name) >= 1, f"baselines.{name} must be >= 1"))
    checks += [
        (bl.learning_rate > 0, "baselines.learning_rate must be > 0"),
        (bl.sac_learning_starts >= 0, "baselines.sac_learning_starts must be >= 0"),
        (bool(bl.ppo_hidden) and bool(bl.sac_hidden)
         and all(h >= 1 for h in (*bl.ppo_hidden, *bl.sac_hidden)),
         "baselines.ppo_hidden and sac_hidden must be non-empty, every entry >= 1"),
    ]
    n, me, d = cfg.neat, cfg.map_elites, cfg.descriptor
    for name in ("p_weight", "p_add_node", "p_add_conn", "p_del_conn", "p_crossover"):
        checks.append((0.0 <= getattr(n, name) <= 1.0, f"neat.{name} must be in [0, 1]"))
    checks += [
        (n.activation in ("tanh", "elu"), "neat.activation must be 'tanh' or 'elu'"),
        (n.sigma_weight >= 0 and n.init_weight_std >= 0, "neat weight stds must be >= 0"),
        (me.temperature > 0, "map_elites.temperature must be > 0"),
        (me.log_every >= 1, "map_elites.log_every must be >= 1"),
        (me.checkpoint_every >= 1, "map_elites.checkpoint_every must be >= 1"),
        (d.pilot_episodes >= 1, "descriptor.pilot_episodes must be >= 1"),
        (d.epsilon > 0, "descriptor.epsilon must be > 0"),
    ]
    for name in ("rho_range", "eta_range", "kappa_range"):
        lo, hi = getattr(d, name)
        checks.append((hi > lo, f"descriptor.{name} must have p99 > p1"))
    for name in ("train_dropout", "train_noise", "train_outage_rate", "train_heat_intensity",
                 "train_plume_sources", "train_water_depth"):
        lo, hi = getattr(me, name)
        checks.append((0 <= lo <= hi, f"map_elites.{name} must be 0 <= lo <= hi"))
    for fam in FAMILIES:
        f = cfg.scenarios.family(fam)
        checks.append((f.odometry_drift in ("moderate", "high"),
                       f"scenarios.{fam}.odometry_drift must be 'moderate' or 'high'"))
        for name in ("n_rooms", "n_victims", "n_hazards", "n_dynamic"):
            lo, hi = getattr(f, name)
            checks.append((0 <= lo <= hi, f"scenarios.{fam}.{name} must be 0 <= lo <= hi"))
        checks.append((f.n_victims[0] >= 1, f"scenarios.{fam}.n_victims must start at >= 1"))
    for ok, message in checks:
        if not ok:
            raise ConfigError(message)
    return cfg
