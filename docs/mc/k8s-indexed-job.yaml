# Kubernetes Indexed Job: 16 pods, each gets JOB_COMPLETION_INDEX in 0..15; the shard count
# is passed with --shard-count (Kubernetes does not export the completion count).
# The results directory must be shared by the pods (a ReadWriteMany volume).
apiVersion: batch/v1
kind: Job
metadata:
  name: tagloop-mc
spec:
  completionMode: Indexed
  completions: 16
  parallelism: 16
  backoffLimitPerIndex: 2
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: mc
          image: tagloop:latest
          command: ["tagloop", "mc", "circle", "--runs", "1000",
                    "--shard-count", "16", "--out", "/results/mc-circle"]
          resources:
            requests: {cpu: "2", memory: 1Gi}
          volumeMounts:
            - {name: results, mountPath: /results}
      volumes:
        - name: results
          persistentVolumeClaim: {claimName: tagloop-results}
