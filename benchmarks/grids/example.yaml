# sosrl sweep --out runs/sweep_example --grid benchmarks/grids/example.yaml --jobs 2
#
# How DDPG-QP's safety and return depend on the robust margin k_delta and the barrier decay gamma_b
# (Cheng et al.: k_d = 1.5, gamma_b = 0.5): 3 x 2 cells, 2 seeds, 20 episodes.
algos: [ddpg-qp]
seeds: 2            # seeds 0 and 1; or a list, e.g. [0, 4, 7]
episodes: 20
set:                # every cell
  agent.noise_sigma: 0.3
axes:               # the cartesian product of these values
  model.k_delta: [1.0, 1.5, 2.0]
  filter.gamma_b: [0.3, 0.5]
