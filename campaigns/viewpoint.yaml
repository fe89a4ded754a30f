# Viewpoint robustness for every method (results/viewpoint/): VGGT-DP, DP, DP3 and the state policy on disassemble
# and stick-pull, per-step camera noise and fixed offsets, without and with viewpoint augmentation (demos rendered
# from moved cameras, demos.view_augment); DP3 also with its rig out of calibration.
#   .venv/bin/python scripts/campaign.py status campaigns/viewpoint.yaml
#   .venv/bin/python scripts/campaign.py run campaigns/viewpoint.yaml --commit
profiles:
  no_augment: results/viewpoint/params.yaml
  no_augment-nominal: results/viewpoint/nominal-params.yaml
  augment: results/viewpoint/augment-params.yaml
  augment-nominal: results/viewpoint/augment-nominal-params.yaml
  augment-frame: results/viewpoint/augment-frame-params.yaml
cells:
  - {profile: no_augment, viewpoint: true}
  - {profile: no_augment-nominal, methods: [dp3], models_from: no_augment, viewpoint: true}
  - {profile: augment, viewpoint: true}
  - {profile: augment-nominal, methods: [dp3], models_from: augment, viewpoint: true}
  - {profile: augment-frame, methods: [vggt_dp], viewpoint: true}   # a pose per frame, not per window
results: results/viewpoint/cells/{profile}/{method}/{task}.json
tables:
  - cmd: python scripts/viewpoint_table.py results/viewpoint
    deps: [scripts/viewpoint_table.py]
    outs: [results/viewpoint/summary.json, results/viewpoint/viewpoint.md, results/viewpoint/viewpoint.png]
