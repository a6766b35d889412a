# Stable contrastive RL with the authors' choices: every value is the schema default (crl/config.py);
# this file only names the algorithm.
name: stable_crl
