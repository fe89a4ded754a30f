# The precision levers (results/precision/README.md), written by `scripts/precision.py declare` from
# results/precision/levers.yaml: edit that file and declare again.
#   .venv/bin/python scripts/campaign.py run campaigns/precision.yaml --cells paper:vggt_dp:reach-v3 --commit
profiles:
  paper: results/precision/profiles/paper.yaml
  replan_4: results/precision/profiles/replan_4.yaml
  replan_2: results/precision/profiles/replan_2.yaml
  layer_1: results/precision/profiles/layer_1.yaml
  views_gripper: results/precision/profiles/views_gripper.yaml
  prune_875: results/precision/profiles/prune_875.yaml
  prune_0: results/precision/profiles/prune_0.yaml
  proprio_0: results/precision/profiles/proprio_0.yaml
  proprio_01: results/precision/profiles/proprio_01.yaml
  width_64: results/precision/profiles/width_64.yaml
  res_224: results/precision/profiles/res_224.yaml
  pool_2_width_64: results/precision/profiles/pool_2_width_64.yaml
  shift_6: results/precision/profiles/shift_6.yaml
  demos_40: results/precision/profiles/demos_40.yaml
  fresh_seeds: results/precision/profiles/fresh_seeds.yaml
  position_embed: results/precision/profiles/position_embed.yaml
  seeds_23: results/precision/profiles/seeds_23.yaml
  position_embed_seeds_23: results/precision/profiles/position_embed_seeds_23.yaml
  pool_attention: results/precision/profiles/pool_attention.yaml
  pool_coordinates: results/precision/profiles/pool_coordinates.yaml
  keypoints: results/precision/profiles/keypoints.yaml
  keypoints_hand: results/precision/profiles/keypoints_hand.yaml
  goal_frames: results/precision/profiles/goal_frames.yaml
  goal_demos: results/precision/profiles/goal_demos.yaml
  goal_frames_only: results/precision/profiles/goal_frames_only.yaml
  goal_frames_only_seeds_23: results/precision/profiles/goal_frames_only_seeds_23.yaml
  goal_object_frames_only: results/precision/profiles/goal_object_frames_only.yaml
  goal_object_frames_only_seeds_23: results/precision/profiles/goal_object_frames_only_seeds_23.yaml
cells:
- profile: paper
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - dp
  - dp3
  - state
  models_from: paper
- profile: replan_4
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - state
  models_from: paper
- profile: replan_2
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - state
  models_from: paper
- profile: layer_1
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: views_gripper
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - state
- profile: prune_875
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: prune_0
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: proprio_0
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: proprio_01
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: width_64
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: res_224
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - state
- profile: pool_2_width_64
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: shift_6
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: demos_40
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - state
- profile: fresh_seeds
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - state
  models_from: paper
- profile: position_embed
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: seeds_23
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - state
- profile: position_embed_seeds_23
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - state
- profile: pool_attention
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: pool_coordinates
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: keypoints
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: keypoints_hand
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: goal_frames
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: goal_demos
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: goal_frames_only
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: goal_frames_only_seeds_23
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - state
- profile: goal_object_frames_only
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
- profile: goal_object_frames_only_seeds_23
  tasks:
  - reach-v3
  - stick-pull-v3
  - pick-out-of-hole-v3
  methods:
  - vggt_dp
  - state
results: results/precision/{profile}/{method}/{task}.json
tables:
- cmd: python scripts/precision.py summary
  outs:
  - results/precision/levers.json
  - results/precision/pooled.json
  - results/precision/summary.json
  - results/precision/levers.md
  - results/precision/levers.png
  deps:
  - scripts/precision.py
  - results/precision/levers.yaml
