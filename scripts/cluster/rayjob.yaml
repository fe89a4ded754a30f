# A campaign on Kubernetes with KubeRay (https://docs.ray.io/en/latest/cluster/kubernetes/): a RayJob whose head
# and workers run the project's image (scripts/container.sh build, pushed to your registry) with the project
# folder on a ReadWriteMany volume every pod mounts at the same path, and MLflow at an `mlflow server`.
#   kubectl apply -f scripts/cluster/rayjob.yaml          # after setting image, claimName and the MLflow URI
apiVersion: ray.io/v1
kind: RayJob
metadata:
  name: vggtdp-ten-task
spec:
  entrypoint: python scripts/campaign.py run campaigns/ten-task.yaml --ray --commit
  shutdownAfterJobFinishes: true
  ttlSecondsAfterFinished: 600
  runtimeEnvYAML: |
    env_vars:
      MLFLOW_TRACKING_URI: http://mlflow.vggtdp.svc:5000
      MUJOCO_GL: egl
  rayClusterSpec:
    rayVersion: "2.61.0"
    headGroupSpec:
      rayStartParams:
        num-cpus: "0"                       # the head runs the driver only
        dashboard-host: 0.0.0.0
      template:
        spec:
          containers:
            - name: ray-head
              image: registry.example.org/vggtdp:latest     # scripts/container.sh build, then push
              workingDir: /srv/vggtdp
              resources: {limits: {cpu: "2", memory: 8Gi}}
              volumeMounts: [{name: project, mountPath: /srv/vggtdp}]
          volumes:
            - name: project
              persistentVolumeClaim: {claimName: vggtdp-project}   # ReadWriteMany: the clone, stores, DVC cache
    workerGroupSpecs:
      - groupName: cpu
        replicas: 4
        minReplicas: 1
        maxReplicas: 16
        rayStartParams: {num-cpus: "16"}
        template:
          spec:
            containers:
              - name: ray-worker
                image: registry.example.org/vggtdp:latest
                workingDir: /srv/vggtdp
                resources: {limits: {cpu: "16", memory: 64Gi}}
                volumeMounts: [{name: project, mountPath: /srv/vggtdp}]
            volumes:
              - name: project
                persistentVolumeClaim: {claimName: vggtdp-project}
      - groupName: gpu
        replicas: 0
        minReplicas: 0
        maxReplicas: 8
        rayStartParams: {num-cpus: "8", num-gpus: "1"}
        template:
          spec:
            containers:
              - name: ray-worker
                image: registry.example.org/vggtdp:cuda   # TORCH_INDEX_URL=... scripts/container.sh build
                workingDir: /srv/vggtdp
                resources: {limits: {cpu: "8", memory: 64Gi, nvidia.com/gpu: 1}}
                volumeMounts: [{name: project, mountPath: /srv/vggtdp}]
            volumes:
              - name: project
                persistentVolumeClaim: {claimName: vggtdp-project}
