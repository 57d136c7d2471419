# The whole system on one host: the official Zenoh router, PostgreSQL and the
# five services (one image, one command each). Configuration is by MM_* env vars.
# Published ports are bound to 127.0.0.1 unless MM_BIND_ADDRESS says otherwise.
# `docker compose --profile ros up` adds the ROS 2 bridge (services/ros2): a ROS 2 node on
# rmw_zenoh_cpp connects to the same router (tcp/<host>:7447) and sees /rh/joint_states.
# The bus is secured: the router (docker/router.json5) admits only the users of
# secrets/bus_users.txt and lets each do only its part; every service logs in with its own
# password (a compose secret). Make them first: `manifolds secure credentials`
# (docs/operations.md, "Running it securely").
name: manipulation-manifolds

x-service: &service
  image: manipulation-manifolds:latest
  build:
    context: .
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  environment: &service-env
    MM_BUS_CONNECT: tcp/router:7447
    MM_BUS_PASSWORD_FILE: /run/secrets/bus_password
    MM_STORE_URL: http://store:8070
  depends_on: &service-deps
    router:
      condition: service_healthy

services:
  router:
    image: eclipse/zenoh:1.10.2
    init: true
    # The REST plugin (health check only) runs inside the router, past its access control:
    # bound to the container's loopback, so no other container reaches it.
    command: ["--config", "/etc/zenoh/router.json5", "--listen", "tcp/0.0.0.0:7447",
              "--no-multicast-scouting", "--rest-http-port", "127.0.0.1:8000"]
    volumes:
      - ./docker/router.json5:/etc/zenoh/router.json5:ro
    secrets:
      - source: bus_users
        target: bus_users
    ports:
      - "${MM_BIND_ADDRESS:-127.0.0.1}:7447:7447"
    healthcheck:
      test: ["CMD-SHELL", "wget -q -O- http://127.0.0.1:8000/@/*/router >/dev/null || exit 1"]
      interval: 5s
      timeout: 3s
      retries: 12

  postgres:
    image: postgres:16-alpine
    environment:
      POSTGRES_USER: manifolds
      POSTGRES_PASSWORD: manifolds
      POSTGRES_DB: manifolds
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U manifolds -d manifolds"]
      interval: 5s
      timeout: 3s
      retries: 12

  store:
    <<: *service
    command: ["python", "-m", "services.store"]
    secrets:
      - source: bus_password_store
        target: bus_password
      - store_token
    environment:
      <<: *service-env
      MM_BUS_USERNAME: store
      MM_STORE_HOST: 0.0.0.0
      MM_STORE_PORT: "8070"
      MM_STORE_DATABASE_URL: postgresql+psycopg://manifolds:manifolds@postgres:5432/manifolds
      # Writes need this token (docs/store.md); there is no blank default.
      MM_STORE_TOKEN_FILE: /run/secrets/store_token
    ports:
      - "${MM_BIND_ADDRESS:-127.0.0.1}:8070:8070"
    depends_on:
      <<: *service-deps
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8070/healthz', timeout=2)"]
      interval: 5s
      timeout: 3s
      retries: 12

  physics:
    <<: *service
    command: ["python", "-m", "services.physics"]
    secrets:
      - source: bus_password_physics
        target: bus_password
    environment:
      <<: *service-env
      MM_BUS_USERNAME: physics
      MM_PHYSICS_SPEED: "1"
    healthcheck:
      <<: &alive-check
        interval: 10s
        timeout: 5s
        retries: 6
      test: ["CMD", "manifolds", "status", "--require", "physics"]

  # Door-evaluation workers, as many as asked for (docs/deploy.md):
  #   docker compose --profile workers up -d --scale physics-worker=4
  # Each replica takes its container's host name ($HOSTNAME, set by Docker) as its hand
  # id, so the hands differ; `manifolds evaluate --task door-opening` finds them on the
  # bus and shares the trials out.
  physics-worker:
    <<: *service
    profiles: ["workers"]
    command: ["sh", "-c", "MM_PHYSICS_HAND=w$${HOSTNAME} MM_BUS_INSTANCE=w$${HOSTNAME} exec python -m services.physics"]
    secrets:
      - source: bus_password_physics
        target: bus_password
    environment:
      <<: *service-env
      MM_BUS_USERNAME: physics
      MM_PHYSICS_TASK: door-opening
      MM_PHYSICS_CLOCK: lockstep
    healthcheck:
      <<: *alive-check
      test: ["CMD", "manifolds", "status", "--require", "physics"]

  datasource:
    <<: *service
    command: ["python", "-m", "services.datasource"]
    secrets:
      - source: bus_password_datasource
        target: bus_password
    environment:
      <<: *service-env
      MM_BUS_USERNAME: datasource
      MM_DATA_DIR: /data  # `out` names in record requests land here
    volumes:
      - demos:/data
    depends_on:
      <<: *service-deps
      physics:
        condition: service_healthy
    healthcheck:
      <<: *alive-check
      test: ["CMD", "manifolds", "status", "--require", "datasource"]

  trainer:
    <<: *service
    command: ["python", "-m", "services.trainer"]
    secrets:
      - source: bus_password_trainer
        target: bus_password
      - store_token  # the trainer uploads
    environment:
      <<: *service-env
      MM_BUS_USERNAME: trainer
      MM_STORE_TOKEN_FILE: /run/secrets/store_token
      MM_DATA_DIR: /data  # `dataset` names in train requests are read from here
    volumes:
      - demos:/data:ro
    depends_on:
      <<: *service-deps
      store:
        condition: service_healthy
    healthcheck:
      <<: *alive-check
      test: ["CMD", "manifolds", "status", "--require", "trainer"]

  controller:
    <<: *service
    command: ["python", "-m", "services.controller"]
    secrets:
      - source: bus_password_controller
        target: bus_password
    environment:
      <<: *service-env
      MM_BUS_USERNAME: controller
    depends_on:
      <<: *service-deps
      store:
        condition: service_healthy
      physics:
        condition: service_healthy
    healthcheck:
      <<: *alive-check
      test: ["CMD", "manifolds", "status", "--require", "controller"]

  ros2:
    <<: *service
    profiles: ["ros"]
    command: ["python", "-m", "services.ros2"]
    secrets:
      - source: bus_password_ros2
        target: bus_password
    environment:
      <<: *service-env
      MM_BUS_USERNAME: ros2
      MM_ROS2_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}
    depends_on:
      <<: *service-deps
      physics:
        condition: service_healthy
    healthcheck:
      <<: *alive-check
      test: ["CMD", "manifolds", "status", "--require", "ros2"]

volumes:
  pgdata:
  demos:

# `manifolds secure credentials` writes these (MM_SECRETS_DIR to keep them elsewhere).
secrets:
  # The store's write token (the store and the trainer; no blank default): one line, e.g.
  #   python -c "import secrets; print(secrets.token_hex(32))" > secrets/store_token.txt
  store_token:
    file: ${MM_SECRETS_DIR:-./secrets}/store_token.txt
  bus_users:
    file: ${MM_SECRETS_DIR:-./secrets}/bus_users.txt
  bus_password_store:
    file: ${MM_SECRETS_DIR:-./secrets}/bus_password_store.txt
  bus_password_physics:
    file: ${MM_SECRETS_DIR:-./secrets}/bus_password_physics.txt
  bus_password_datasource:
    file: ${MM_SECRETS_DIR:-./secrets}/bus_password_datasource.txt
  bus_password_trainer:
    file: ${MM_SECRETS_DIR:-./secrets}/bus_password_trainer.txt
  bus_password_controller:
    file: ${MM_SECRETS_DIR:-./secrets}/bus_password_controller.txt
  bus_password_ros2:
    file: ${MM_SECRETS_DIR:-./secrets}/bus_password_ros2.txt
