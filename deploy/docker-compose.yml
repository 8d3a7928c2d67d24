# Two sampler replicas behind one zenoh router; planners connect to the router
# (ZenohSamplerClient("tcp/<host>:7447", token)) or to a replica's HTTP port.
# Run from the repository root (needs BuildKit, the default builder of docker >= 23):
#   DIMSAM_API_TOKEN=... docker compose -f deploy/docker-compose.yml up --build
#   DIMSAM_API_TOKEN=... docker compose -f deploy/docker-compose.yml run --rm planner
services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes: ["./zenoh-router.json5:/etc/zenoh/router.json5:ro"]
    ports: ["7447:7447"]

  sampler-0: &sampler
    build: { context: .., dockerfile: deploy/Dockerfile }
    image: dimsam-sampler:cpu
    depends_on: [zenoh-router]
    environment: &env
      # The image binds 0.0.0.0 (DIMSAM_HOST) inside the container, so the token is required;
      # ports are published on the host's loopback only.
      DIMSAM_API_TOKEN: ${DIMSAM_API_TOKEN:?set DIMSAM_API_TOKEN}
      DIMSAM_REPLICA_ID: sampler-0
      DIMSAM_ZENOH_CONFIG: /opt/dimsam/deploy/sampler-zenoh.json5
      DIMSAM_TORCH_THREADS: "1"
    ports: ["127.0.0.1:8765:8765"]

  sampler-1:
    <<: *sampler
    environment:
      <<: *env
      DIMSAM_REPLICA_ID: sampler-1
    ports: ["127.0.0.1:8766:8765"]

  # The slim planner image (no torch), run on demand: `docker compose run --rm planner`.
  planner:
    profiles: [planner]
    build: { context: .., dockerfile: deploy/planner.Dockerfile }
    image: dimsam-planner:latest
    depends_on: [sampler-0, sampler-1]
    environment:
      DIMSAM_API_TOKEN: ${DIMSAM_API_TOKEN:?set DIMSAM_API_TOKEN}
    command: ["plan", "--task", "close", "--service", "zenoh/tcp/zenoh-router:7447", "--json"]
