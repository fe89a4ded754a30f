# The paper's protocol beside the held-out score (results/protocol/): every method on four tasks at the ten-task
# budgets, 15 EMA snapshots each on fresh episodes, the shipped snapshot on 100 check seeds.
#   .venv/bin/python scripts/campaign.py status campaigns/protocol.yaml
#   .venv/bin/python scripts/campaign.py run campaigns/protocol.yaml --commit           # this machine
#   .venv/bin/python scripts/campaign.py run campaigns/protocol.yaml --ray --commit     # a Ray cluster
profiles:
  protocol: results/protocol/params.yaml
cells:
  - profile: protocol          # every task of the profile, every method it runs
results: results/protocol/cells/{method}/{task}.json
tables:
  - cmd: python scripts/protocol_table.py results/protocol
    deps: [scripts/protocol_table.py]
    outs: [results/protocol/summary.json, results/protocol/protocol.md, results/protocol/inflation.png]
