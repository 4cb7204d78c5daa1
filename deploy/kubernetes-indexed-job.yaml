# A folder of captures on Kubernetes: an Indexed Job of one pod per capture, each pod one
# hmcpso-master with its local workers (docs/deploy.md, "Kubernetes"). The captures and the
# results live on the PersistentVolumeClaim "hmcpso-data": captures/ (read) and batch/ (written).
# Each step is one object of this file, picked by its label:
#
#   kubectl apply -f deploy/kubernetes-indexed-job.yaml -l hmcpso/step=storage   # only if you have no claim yet
#   kubectl apply -f deploy/kubernetes-indexed-job.yaml -l hmcpso/step=list
#   kubectl wait --for=condition=complete job/hmcpso-batch-list --timeout=30m
#   N=$(kubectl logs job/hmcpso-batch-list)                      # the number of captures
#   sed "s/^  completions: 1 .*/  completions: $N/" deploy/kubernetes-indexed-job.yaml \
#     | kubectl apply -f - -l hmcpso/step=track
#   until kubectl get job/hmcpso-batch-track -o jsonpath='{.status.conditions[?(@.status=="True")].type}' \
#     | grep -qE 'Complete|Failed'; do sleep 60; done   # Failed: some capture failed (the summary says which)
#   kubectl apply -f deploy/kubernetes-indexed-job.yaml -l hmcpso/step=summary
#   kubectl logs -f job/hmcpso-batch-summary                     # the table; batch/summary.csv and .md on the claim
#
# To track again (after a fix, or for the captures that failed): delete the three Jobs and apply
# again; finished captures are skipped, interrupted ones resume from their journal.
apiVersion: v1
kind: PersistentVolumeClaim
metadata:
  name: hmcpso-data
  labels: {app: hmcpso, hmcpso/step: storage}
spec:
  accessModes: [ReadWriteMany]  # the pods of many nodes write their results at once
  resources:
    requests: {storage: 200Gi}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: hmcpso-batch-list
  labels: {app: hmcpso, hmcpso/step: list}
spec:
  backoffLimit: 0
  template:
    metadata:
      labels: {app: hmcpso, hmcpso/step: list}
    spec:
      restartPolicy: Never
      securityContext: {fsGroup: 10001}  # the image's user may write the claim
      containers:
        - name: list
          image: hmcpso-dist:latest
          command: ["hmcpso", "batch", "list", "/data/captures", "--out", "/data/batch", "--count"]
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: hmcpso-data}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: hmcpso-batch-track
  labels: {app: hmcpso, hmcpso/step: track}
spec:
  completionMode: Indexed  # each pod gets JOB_COMPLETION_INDEX, the capture's index in captures.tsv
  completions: 1  # = the number of captures (set by the sed line above)
  parallelism: 20  # pods at a time
  backoffLimitPerIndex: 2  # each capture is tried 3 times at most; one that fails does not stop the others
  podFailurePolicy:  # (backoffLimitPerIndex and FailIndex: Kubernetes 1.29 or later)
    rules:
      - action: FailIndex  # exit 2: bad input (a broken capture); trying again cannot help
        onExitCodes: {containerName: track, operator: In, values: [2]}
      - action: Ignore  # an evicted or pre-empted pod is no failed attempt; its run resumes
        onPodConditions:
          - {type: DisruptionTarget}
  template:
    metadata:
      labels: {app: hmcpso, hmcpso/step: track}
    spec:
      restartPolicy: Never  # a pod failure policy needs it; a new pod resumes the journal
      terminationGracePeriodSeconds: 60  # SIGTERM: the master stops its workers, every finished frame kept
      securityContext: {fsGroup: 10001}
      containers:
        - name: track
          image: hmcpso-dist:latest
          # --local 3 and not auto: a container's CPU limit is a quota, not the set of cores
          # the process sees, so auto would count the node's cores. 4 CPUs: master + 3 workers.
          command: ["hmcpso", "batch", "track", "/data/batch", "--", "--local", "3"]
          resources:
            requests: {cpu: "4", memory: 2Gi}
            limits: {cpu: "4", memory: 4Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: hmcpso-data}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: hmcpso-batch-summary
  labels: {app: hmcpso, hmcpso/step: summary}
spec:
  backoffLimit: 0
  template:
    metadata:
      labels: {app: hmcpso, hmcpso/step: summary}
    spec:
      restartPolicy: Never
      securityContext: {fsGroup: 10001}
      containers:
        - name: summary
          image: hmcpso-dist:latest
          command: ["hmcpso", "batch", "summary", "/data/batch"]
          volumeMounts:
            - {name: data, mountPath: /data}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: hmcpso-data}
