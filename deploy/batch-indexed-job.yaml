# `stylenet batch` as a Kubernetes Indexed Job: one pod per shard, one GPU per pod. Each pod
# stylizes the pairs k with k mod N = its index, skips outputs already written (so a retried or
# restarted pod resumes), and writes out/manifest-I-of-N.jsonl. See docs/batch.md.
#
# Fill in: the image (the `stylenet` binary, the weights/ folder made by tools/weights.sh, and a
# Vulkan driver: the NVIDIA container toolkit's, or mesa-vulkan-drivers for CPU nodes), the
# volume holding models/ and pairs.csv, and N in three places (completions, parallelism, --shard).
apiVersion: batch/v1
kind: Job
metadata:
  name: stylenet-batch
spec:
  completionMode: Indexed
  completions: 8          # N shards
  parallelism: 8          # pods at once (one GPU each)
  backoffLimitPerIndex: 2 # a failed shard is retried; finished pairs are skipped on retry
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: stylenet
          image: registry.example.com/stylenet:latest
          workingDir: /opt/stylenet   # holds weights/ (or set STYLENET_WEIGHTS)
          args:
            - --json
            - batch
            - --pairs
            - /data/pairs.csv
            - --out
            - /data/out
            - --shard
            - $(JOB_COMPLETION_INDEX)/8   # Kubernetes expands $(VAR) from the pod's env
          resources:
            limits:
              nvidia.com/gpu: 1
          volumeMounts:
            - name: data
              mountPath: /data
      volumes:
        - name: data
          persistentVolumeClaim:
            claimName: stylenet-data
