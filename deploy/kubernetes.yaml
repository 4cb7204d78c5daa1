# hmcpso-dist on Kubernetes: a master Job behind a Service, and a Job of 3 workers.
#
#   hmcpso keys generate keys/
#   kubectl create secret generic hmcpso-keys \
#     --from-file=master.key=keys/master.key --from-file=master.key_secret=keys/master.key_secret \
#     --from-file=worker.key=keys/workers/worker.key --from-file=worker.key_secret=keys/worker.key_secret
#   kubectl apply -f deploy/kubernetes.yaml
# The capture and the result live on the PersistentVolumeClaim "hmcpso-data" (capture/, result/).
apiVersion: v1
kind: Service
metadata:
  name: hmcpso-master
spec:
  selector: {app: hmcpso, role: master}
  ports:
    - {name: zmq, port: 5750, targetPort: 5750}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: hmcpso-master
spec:
  backoffLimit: 3  # a restarted master resumes from its journal (HMCPSO_RESUME)
  template:
    metadata:
      labels: {app: hmcpso, role: master}
    spec:
      restartPolicy: OnFailure
      containers:
        - name: master
          image: hmcpso-dist:latest
          command: ["hmcpso-master"]
          ports: [{containerPort: 5750}]
          env:
            - {name: HMCPSO_CAPTURE, value: /data/capture}
            - {name: HMCPSO_OUT, value: /data/result}
            - {name: HMCPSO_EXPECT_WORKERS, value: "3"}
            - {name: HMCPSO_BIND, value: "tcp://0.0.0.0:5750"}
            - {name: HMCPSO_KEYS, value: /keys}
            - {name: HMCPSO_RESUME, value: "1"}
          resources:
            requests: {cpu: "1", memory: 1Gi}
          volumeMounts:
            - {name: data, mountPath: /data}
            - {name: keys, mountPath: /keys, readOnly: true}
      volumes:
        - name: data
          persistentVolumeClaim: {claimName: hmcpso-data}
        - name: keys
          secret:
            secretName: hmcpso-keys
            items:  # the master's pair and the allow-list of worker public keys
              - {key: master.key, path: master.key}
              - {key: master.key_secret, path: master.key_secret}
              - {key: worker.key, path: workers/worker.key}
---
apiVersion: batch/v1
kind: Job
metadata:
  name: hmcpso-workers
spec:
  parallelism: 3
  completions: 3
  backoffLimit: 6
  template:
    metadata:
      labels: {app: hmcpso, role: worker}
    spec:
      restartPolicy: OnFailure  # a worker that comes back joins at the next frame
      containers:
        - name: worker
          image: hmcpso-dist:latest
          command: ["hmcpso-worker"]
          env:
            - {name: HMCPSO_MASTER, value: "tcp://hmcpso-master:5750"}
            - {name: HMCPSO_KEYS, value: /keys}
            - {name: HMCPSO_MASTER_TIMEOUT, value: "120"}
          resources:
            requests: {cpu: "1", memory: 256Mi}
            limits: {memory: 512Mi}
          volumeMounts:
            - {name: keys, mountPath: /keys, readOnly: true}
      volumes:
        - name: keys
          secret:
            secretName: hmcpso-keys
            items:  # the master's public key and this worker's own pair
              - {key: master.key, path: master.key}
              - {key: worker.key_secret, path: worker.key_secret}
