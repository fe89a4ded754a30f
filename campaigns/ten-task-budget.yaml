# The ten-task campaign's budget curves (results/ten-task/README.md, "How it runs", item 1): the state policy on
# the ten tasks to 3,000 steps, an EMA snapshot every 250 steps; scripts/budget_curves.py turns the cells into
# each task's training budget and the ten-task profile.
#   .venv/bin/python scripts/campaign.py run campaigns/ten-task-budget.yaml --commit
profiles:
  budget: results/ten-task/budget-params.yaml
cells:
  - profile: budget
results: results/ten-task/budget/{method}/{task}.json
tables:
  - cmd: python scripts/budget_curves.py results/ten-task/budget --profile results/ten-task/params.yaml
    deps: [scripts/budget_curves.py]
    outs: [results/ten-task/budget/budget.json, results/ten-task/budget/budget.md, results/ten-task/budget/budget.png,
           results/ten-task/params.yaml]
