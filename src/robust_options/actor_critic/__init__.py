"""The actor-critic family: deep ROPI, a PPO-style robust actor-critic with option heads.

The paper's ROPI (Algorithm 1) alternates robust policy evaluation and a policy-gradient
step; the linear family has it with RPVI and compatible features, the deep family its DQN
branch. This family is its deep actor-critic form: PPO (Schulman et al. 2017) whose
critic's one-step backup may be the robust one over the uncertainty set, beside the
robust baselines users compare against (domain randomisation, EPOpt, the episode-static
adversary). ``algo`` picks the switches (:data:`~.config.AC_ALGORITHMS`):

==============  ===========================================  ==============================
algo            acting models                                critic's backup
==============  ===========================================  ==============================
ppo             nominal                                      the transition stepped
ppo-dr          drawn from the set (or box) at every reset   the transition stepped
ppo-dr-worst    often the held model of lowest recent return the transition stepped
epopt           drawn; the policy learns from the worst      the transition stepped
                ``epopt_epsilon`` share of episodes
deep-ropi       nominal                                      min over the set's models
deep-ropi-cvar  nominal                                      CVaR over the set's models
deep-ropi-eps   nominal                                      epsilon-contamination
==============  ===========================================  ==============================

Modules in reading order: :mod:`.config`, :mod:`.network` (option heads, distributions),
:mod:`.losses` (GAE, robust backups, EPOpt, the clipped loss), :mod:`.acting`,
:mod:`.ppo` (the run), :mod:`.family` (what ``train.py`` drives).
"""

from robust_options.actor_critic.config import AC_ALGORITHMS, ACConfig
from robust_options.actor_critic.ppo import PPO, make_ppo

__all__ = ["AC_ALGORITHMS", "PPO", "ACConfig", "make_ppo"]
