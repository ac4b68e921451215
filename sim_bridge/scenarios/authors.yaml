# Set-up "authors" (SPEC.md, "Two set-ups to reproduce"): the world of the authors' public code
# (tunjiomoniwa/DMARL, folder "MAD_DDQN and CMAD_DDQN_Collaborative_Variants"), laid over default.yaml.
# Selected with --setup authors; the training part (target copy, RMSprop eps, epsilon per episode) is in
# policies/setups.py. A --scenario file and --set overrides still apply on top.

episode:
  layout: fixed                 # one user map drawn once and the same start positions in every episode; authors' code
  layout_seed: 0                # seed of that one map; ours (the authors use one measured map of Dublin bins)

mobility:                       # users do not move: the mobility call is commented out in the authors' main loop
  speed_min_mps: 0.0            # m/s; authors' code
  speed_max_mps: 0.0            # m/s; authors' code
  speed_noise_std_mps: 0.0      # m/s; authors' code

agent:
  coop_tie: 0.0                 # cooperative term 0 when the neighbours' connectivity did not change; authors' code
  neighbourhood_nearest: 3      # the 3 nearest other UAVs by 3-D distance, at any range; authors' code
