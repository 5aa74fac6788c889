# The pipeline DAG. Each stage is `vivla <stage>` (src/vivla/stages.py); params
# come from params.yaml; metrics files are small and committed (cache: false).
stages:
  demos:
    cmd: vivla demos
    deps:
      - src/vivla/data/sources/scripted_demos.py
      - src/vivla/data/store.py
      - src/vivla/data/episode.py
      - src/vivla/data/contact_sheet.py
      - src/vivla/sim
    params:
      - sim
      - demos
    outs:
      - data/demos
    plots:
      - reports/demos_contact_sheet.png
    metrics:
      - metrics/demos.json:
          cache: false
