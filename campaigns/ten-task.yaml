# The ten-task table (results/ten-task/README.md): VGGT-DP, DP, DP3 and the state policy on the paper's ten
# tasks, each at the task's training budget from the state policy's curves (results/ten-task/budget/), beside
# the lookup references VINN (tokens) and VINN (state), which train nothing.
#   .venv/bin/python scripts/campaign.py status campaigns/ten-task.yaml
#   .venv/bin/python scripts/campaign.py run campaigns/ten-task.yaml --commit           # this machine
#   .venv/bin/python scripts/campaign.py run campaigns/ten-task.yaml --ray --commit     # a Ray cluster
profiles:
  ten-task: results/ten-task/params.yaml
  lookup: results/ten-task/lookup-params.yaml   # VINN on tokens and on the state: the memorisation references
cells:
  - profile: ten-task          # every task of the profile, every method it runs
  - profile: lookup
results: results/ten-task/cells/{method}/{task}.json
tables:
  - cmd: python scripts/goal_bands.py results/ten-task/params.yaml results/ten-task/goal_bands.json
    deps: [scripts/goal_bands.py, results/ten-task/params.yaml]
    outs: [results/ten-task/goal_bands.json]
  - cmd: python scripts/ten_task_table.py results/ten-task
    deps: [scripts/ten_task_table.py, results/ten-task/goal_bands.json]
    outs: [results/ten-task/results.json, results/ten-task/results.md, results/ten-task/success.png]
