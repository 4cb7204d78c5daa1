# One master and three workers on one Docker network, CURVE-encrypted (the master binds a
# non-loopback address, so keys are required). Every setting is an HMCPSO_* variable.
#
#   docker build -f deploy/Dockerfile -t hmcpso-dist .
#   mkdir -p data && cp -r /path/to/CAPTURE data/capture   (or: hmcpso synth data/capture ...)
#   docker compose -f deploy/compose.yaml up
# The result appears in ./data/result (poses.csv, joints.trc, run.json).

x-worker: &worker
  image: hmcpso-dist
  command: ["hmcpso-worker"]
  environment:
    HMCPSO_MASTER: tcp://master:5750
    HMCPSO_KEYS: /keys
    HMCPSO_MASTER_TIMEOUT: "60"
  volumes:
    - keys:/keys:ro
  depends_on:
    keys:
      condition: service_completed_successfully
  restart: on-failure

services:
  keys:  # makes the key pairs once; later runs reuse them
    image: hmcpso-dist
    user: "0"
    command: ["sh", "-c", "test -f /keys/master.key || hmcpso keys generate /keys; chown -R 10001 /keys"]
    volumes:
      - keys:/keys

  master:
    image: hmcpso-dist
    command: ["hmcpso-master"]
    environment:
      HMCPSO_CAPTURE: /data/capture
      HMCPSO_OUT: /data/result
      HMCPSO_EXPECT_WORKERS: "3"
      HMCPSO_BIND: tcp://0.0.0.0:5750
      HMCPSO_KEYS: /keys
      HMCPSO_RESUME: "1"  # a restarted master continues from its journal
      HMCPSO_SEED: "0"
    volumes:
      - ../data:/data
      - keys:/keys:ro
    depends_on:
      keys:
        condition: service_completed_successfully

  worker1: *worker
  worker2: *worker
  worker3: *worker

volumes:
  keys:
