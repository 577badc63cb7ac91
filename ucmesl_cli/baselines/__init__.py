"""Baselines of Sec. 7.4: Frontier+PID (``frontier_pid``) and end-to-end PPO/SAC (``rl``).

Importing the package registers their controller kinds: ``frontier-pid``
(``frontier_pid.py``), ``ppo`` and ``sac`` (``rl.py``; torch is imported only when one is
built).
"""

from ucmesl_cli.mission.controllers import register_controller

register_controller("frontier-pid", "ucmesl_cli.baselines.frontier_pid:frontier_pid_controller")
register_controller("ppo", "ucmesl_cli.baselines.rl:rl_controller")
register_controller("sac", "ucmesl_cli.baselines.rl:rl_controller")
