stages:
  demos:
    foreach: ${tasks}
    do:
      cmd: python stages/demos.py --task ${key}
      deps:
        - stages/demos.py
        - vggtdp/config.py
        - vggtdp/envs
        - vggtdp/data
      params:
        - env
        - point_cloud
        - demos
        - tasks.${key}
      outs:
        - data/demos/${key}.zarr
      metrics:
        - metrics/demos/${key}.json:
            cache: false
