# sosrl sweep --out runs/learning_ablation --grid benchmarks/grids/learning_ablation.yaml --jobs 2
#
# The learning ablation as named override sets: what each learning choice does to DDPG-SOSP's return
# under the filter, against the default recipe. 6 cells x 10 seeds x 150 episodes (about 5 min a run).
algos: [ddpg-sosp]
seeds: 10
episodes: 150
cells:
  - name: default
    set: {}
  - name: applied-action            # the replay buffer stores the applied (filtered) action
    set: {agent.replay_action: applied}
  - name: no-compensator            # no learned boosting term abar_phi
    set: {compensator.enabled: false}
  - name: low-noise
    set: {agent.noise_sigma: 0.1}
  - name: td3
    set: {agent.kind: td3}
  - name: sac
    set: {agent.kind: sac}
