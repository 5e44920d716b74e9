# Rendered by `magellan deploy compose` from deploy/sim.toml; edit that file, not this one.
# docker compose -f deploy/compose.yaml up --build   (the same stack as `magellan up sim`, one container per service)
name: magellan
services:
  router:
    build: {context: .., dockerfile: deploy/Dockerfile}
    image: magellan:latest
    command: ["magellan", "router", "--listen", "tcp/0.0.0.0:7447"]
    ports: ["7447:7447"]
  localization:
    image: magellan:latest
    command: ["python", "-m", "services.localization", "--mode", "client", "--connect", "tcp/router:7447", "--course", "/app/services/simulator/courses/robogames.toml", "--clock", "sim", "--set", "clock.lockstep=false"]
    restart: "on-failure"
    depends_on: [router]
  planner:
    image: magellan:latest
    command: ["python", "-m", "services.planner", "--mode", "client", "--connect", "tcp/router:7447", "--course", "/app/services/simulator/courses/robogames.toml", "--clock", "sim", "--set", "planner.seed=1", "--set", "planner.time_limit_s=50", "--set", "clock.lockstep=false"]
    restart: "on-failure"
    depends_on: [router]
  motion:
    image: magellan:latest
    command: ["python", "-m", "services.motion", "--mode", "client", "--connect", "tcp/router:7447", "--clock", "sim", "--set", "clock.lockstep=false"]
    restart: "on-failure"
    depends_on: [router]
  vision:
    image: magellan:latest
    command: ["python", "-m", "services.vision", "--mode", "client", "--connect", "tcp/router:7447", "--clock", "sim", "--set", "clock.lockstep=false"]
    restart: "on-failure"
    depends_on: [router]
  orchestrator:
    image: magellan:latest
    command: ["python", "-m", "services.orchestrator", "--mode", "client", "--connect", "tcp/router:7447", "--clock", "sim", "--set", "orchestrator.state_file=/var/lib/magellan/orchestrator-state.json", "--set", "orchestrator.action_timeout_s=60", "--set", "clock.lockstep=false"]
    restart: "on-failure"
    depends_on: [router, localization, planner, motion, vision]
  bridge:
    image: magellan:latest
    command: ["python", "-m", "services.bridge", "--mode", "client", "--connect", "tcp/router:7447", "--port", "8765", "--host", "0.0.0.0"]
    restart: "on-failure"
    depends_on: [router]
    ports: ["127.0.0.1:8765:8765"]
  simulator:
    image: magellan:latest
    command: ["python", "-m", "services.simulator", "--mode", "client", "--connect", "tcp/router:7447", "--course", "/app/services/simulator/courses/robogames.toml", "--speed", "1", "--seed", "1", "--set", "simulator.lockstep=false", "--set", "simulator.fleet=[]"]
    restart: "no"
    depends_on: [router, orchestrator]
