# demsweep on one big machine: a server and N workers in containers.
#
# First start (from this folder):
#   docker compose up -d server
#   docker compose run --rm tokens        # prints DEMSWEEP_WORK_TOKEN=... and DEMSWEEP_SUBMIT_TOKEN=...
#   # put both lines in deploy/.env (next to this file), then:
#   docker compose up -d worker           # DEMSWEEP_WORKERS replicas (default 2)
#   docker compose up -d --scale worker=6 # or change the count at any time
#
# Submitting from the host (the port is published on loopback only):
#   demsweep submit ../jobs/demo.toml --server http://127.0.0.1:8080 --token "$DEMSWEEP_SUBMIT_TOKEN"
#
# Stopping: `docker compose stop` sends SIGTERM; workers checkpoint, give their leases back and
# exit within stop_grace_period. The database and the settled beds stay in their volumes.

name: demsweep

x-image: &image
  image: demsweep:latest
  build:
    context: ..
    dockerfile: deploy/Dockerfile

services:
  server:
    <<: *image
    command: ["demsweep", "serve", "--db", "/data/demsweep.db", "--listen", "0.0.0.0:8080"]
    volumes:
      - db:/data
    ports:
      # Loopback of the host only; widen it (e.g. "8080:8080") to let other machines in.
      - "127.0.0.1:8080:8080"
    restart: unless-stopped
    stop_grace_period: 30s

  # One-shot: creates a work token and a submit token in the server's database and prints
  # them (only their hashes are stored, so save the output). Run it once per token pair:
  #   docker compose run --rm tokens
  tokens:
    <<: *image
    profiles: ["setup"]
    depends_on:
      server:
        condition: service_healthy
    volumes:
      - db:/data
    restart: "no"
    entrypoint: ["/bin/sh", "-ec"]
    command:
      - |
        echo "DEMSWEEP_WORK_TOKEN=$$(demsweep token create --db /data/demsweep.db --role work)"
        echo "DEMSWEEP_SUBMIT_TOKEN=$$(demsweep token create --db /data/demsweep.db --role submit)"

  worker:
    <<: *image
    # Workers speak HTTP to the server only; they never open the database.
    command:
      - demsweep
      - worker
      - --server
      - http://server:8080
      - --threads
      - "${DEMSWEEP_THREADS:-2}"
    environment:
      # Read by `demsweep worker` as --token (kept off the command line).
      # Empty until deploy/.env has it: the worker then exits with "a worker needs --token".
      DEMSWEEP_TOKEN: ${DEMSWEEP_WORK_TOKEN:-}
      DEMSWEEP_BED_CACHE: /cache/beds
    volumes:
      # Settled beds, shared by all replicas (written atomically, so sharing is safe).
      - beds:/cache/beds
    depends_on:
      server:
        condition: service_healthy
    deploy:
      replicas: ${DEMSWEEP_WORKERS:-2}
      resources:
        limits:
          cpus: "${DEMSWEEP_THREADS:-2}"
    restart: unless-stopped
    # Time for the final checkpoint upload after SIGTERM.
    stop_grace_period: 5m

volumes:
  db:
  beds:
