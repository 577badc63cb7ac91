"""Gymnasium environments over the rescue mission (registered on import).

* ``ucmesl/RescueNav-v0``: o_t -> (v, omega), the Eq. 1-6 reward (end-to-end RL baselines).
* ``ucmesl/SkillSelect-v0``: g_t -> one of the archive's K elites (the learned selector).
"""

from gymnasium.envs.registration import register, registry

if "ucmesl/RescueNav-v0" not in registry:
    register(id="ucmesl/RescueNav-v0", entry_point="ucmesl_cli.baselines.rescue_nav:RescueNav")
if "ucmesl/SkillSelect-v0" not in registry:
    register(id="ucmesl/SkillSelect-v0", entry_point="ucmesl_cli.selectors.skill_select:SkillSelect")
