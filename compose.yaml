# The whole system on one host: the official Zenoh router, PostgreSQL and the
# five services (one image, one command each). Configuration is by MM_* env vars.
# Published ports are bound to 127.0.0.1 unless MM_BIND_ADDRESS says otherwise.
# `docker compose --profile ros up` adds the ROS 2 bridge (services/ros2): a ROS 2 node on
# rmw_zenoh_cpp connects to the same router (tcp/<host>:7447) and sees /rh/joint_states.
name: manipulation-manifolds

x-service: &service
  image: manipulation-manifolds:latest
  build:
    context: .
    dockerfile: docker/Dockerfile
  restart: unless-stopped
  environment: &service-env
    MM_BUS_CONNECT: tcp/router:7447
    MM_STORE_URL: http://store:8070
  depends_on: &service-deps
    router:
      condition: service_healthy

services:
  router:
    image: eclipse/zenoh:1.10.2
    init: true
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "8000"]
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
    environment:
      <<: *service-env
      MM_STORE_HOST: 0.0.0.0
      MM_STORE_PORT: "8070"
      MM_STORE_DATABASE_URL: postgresql+psycopg://manifolds:manifolds@postgres:5432/manifolds
      MM_STORE_TOKEN: ${MM_STORE_TOKEN:-}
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
    environment:
      <<: *service-env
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
    environment:
      <<: *service-env
      MM_PHYSICS_TASK: door-opening
      MM_PHYSICS_CLOCK: lockstep
    healthcheck:
      <<: *alive-check
      test: ["CMD", "manifolds", "status", "--require", "physics"]

  datasource:
    <<: *service
    command: ["python", "-m", "services.datasource"]
    environment:
      <<: *service-env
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
    environment:
      <<: *service-env
      MM_STORE_TOKEN: ${MM_STORE_TOKEN:-}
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
    environment:
      <<: *service-env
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
