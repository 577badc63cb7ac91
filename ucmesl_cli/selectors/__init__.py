"""ucmesl_cli.selectors: skill selection over a frozen archive (Sec. 5.4).

Importing the package registers its controller kinds: ``rule`` (Alg. 2 with the rule
selector, ``switching.py``) and ``learned`` (Alg. 2 with the learned selector,
``learned.py``).
"""

from ucmesl_cli.mission.controllers import register_controller

register_controller("rule", "ucmesl_cli.selectors.switching:rule_controller")
register_controller("learned", "ucmesl_cli.selectors.learned:learned_controller")
