# Two sampler replicas behind one zenoh router; planners connect to the router
# (ZenohSamplerClient("tcp/<host>:7447", token)) or to a replica's HTTP port.
# UNTESTED here: docker does not run on the development machine.
# Run from the repository root: docker compose -f deploy/docker-compose.yml up --build
services:
  zenoh-router:
    image: eclipse/zenoh:1.10.2
    command: ["-c", "/etc/zenoh/router.json5"]
    volumes: ["./zenoh-router.json5:/etc/zenoh/router.json5:ro"]
    ports: ["7447:7447"]

  sampler-0: &sampler
    build: { context: .., dockerfile: deploy/Dockerfile }
    depends_on: [zenoh-router]
    environment: &env
      DIMSAM_HOST: 0.0.0.0            # inside the container; publish only on the host's loopback
      DIMSAM_HTTP_PORT: "8765"
      DIMSAM_REPLICA_ID: sampler-0
      DIMSAM_ZENOH_CONFIG: /opt/dimsam/deploy/sampler-zenoh.json5
      DIMSAM_API_TOKEN: ${DIMSAM_API_TOKEN:?set DIMSAM_API_TOKEN}
    ports: ["127.0.0.1:8765:8765"]

  sampler-1:
    <<: *sampler
    environment:
      <<: *env
      DIMSAM_REPLICA_ID: sampler-1
    ports: ["127.0.0.1:8766:8765"]
