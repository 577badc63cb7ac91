"""Gymnasium environments over the ucmesl mission (registered on import)."""

import gymnasium

# The learned selector's environment (Sec. 5.4.3): g_t -> one of the archive's K elites.
if "ucmesl/SkillSelect-v0" not in gymnasium.registry:
    gymnasium.register(id="ucmesl/SkillSelect-v0",
                       entry_point="ucmesl_cli.envs.skill_select:SkillSelect")
