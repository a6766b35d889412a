# Stable contrastive RL with the Monte-Carlo NCE-binary critic (paper Eq. 2) instead of the TD critic.
name: mc_crl
critic_objective: mc
