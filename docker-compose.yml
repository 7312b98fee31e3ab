{
  "x-about": [
    "nashnet across containers: a Zenoh router, the jammer, the recorder, players 1..5 of the",
    "bundled energy scenario and the coordinator (`nashnet run energy --attach`), one container",
    "each, reaching each other by service name. Every nashnet process is a Zenoh peer that",
    "dials the router; gossip scouting then links the peers directly (multicast is off).",
    "  docker compose up --build -d",
    "  docker compose wait coordinator    # until the run ends; its exit code: 0 if every count added up",
    "  docker compose logs coordinator    # the run's summary",
    "  docker compose down",
    "(Not --abort-on-container-exit: the players exit, done, before the recorder and the",
    "coordinator have finished.) The MCAP goes to ./runs/demo.mcap (`nashnet replay` shows it).",
    "This file is JSON, which is YAML, so compose reads it and tests/test_compose.py parses it",
    "exactly with the standard library; tests/test_multihost.py runs these very commands in",
    "Linux network namespaces, with the service names replaced by the namespaces' addresses."
  ],
  "name": "nashnet",
  "services": {
    "router": {
      "image": "eclipse/zenoh:1.10.2",
      "command": ["-l", "tcp/router:7447", "--no-multicast-scouting"]
    },
    "recorder": {
      "build": {"context": ".", "dockerfile": "docker/Dockerfile"},
      "image": "nashnet:0.1.0",
      "command": ["recorder", "--out", "/runs/demo.mcap", "--players", "5", "--expect", "jammer",
                  "-l", "tcp/recorder:7449", "-e", "tcp/router:7447", "--no-multicast-scouting"],
      "environment": {"NASHNET_RUN": "demo", "NASHNET_SCENARIO": "/app/scenarios/energy.toml"},
      "volumes": ["./runs:/runs"],
      "depends_on": ["router"]
    },
    "jammer": {
      "build": {"context": ".", "dockerfile": "docker/Dockerfile"},
      "image": "nashnet:0.1.0",
      "command": ["jammer", "--peers", "player/1,player/2,player/3,player/4,player/5,recorder",
                  "-l", "tcp/jammer:7448", "-e", "tcp/router:7447", "--no-multicast-scouting"],
      "environment": {"NASHNET_RUN": "demo", "NASHNET_SCENARIO": "/app/scenarios/energy.toml"},
      "depends_on": ["router"]
    },
    "player1": {
      "build": {"context": ".", "dockerfile": "docker/Dockerfile"},
      "image": "nashnet:0.1.0",
      "command": ["player", "-l", "tcp/player1:7451", "-e", "tcp/router:7447", "--no-multicast-scouting"],
      "environment": {"NASHNET_ID": "1", "NASHNET_PEERS": "jammer,recorder,player/2,player/5",
                      "NASHNET_RUN": "demo", "NASHNET_SCENARIO": "/app/scenarios/energy.toml"},
      "depends_on": ["router"]
    },
    "player2": {
      "build": {"context": ".", "dockerfile": "docker/Dockerfile"},
      "image": "nashnet:0.1.0",
      "command": ["player", "-l", "tcp/player2:7452", "-e", "tcp/router:7447", "--no-multicast-scouting"],
      "environment": {"NASHNET_ID": "2", "NASHNET_PEERS": "jammer,recorder,player/1,player/3",
                      "NASHNET_RUN": "demo", "NASHNET_SCENARIO": "/app/scenarios/energy.toml"},
      "depends_on": ["router"]
    },
    "player3": {
      "build": {"context": ".", "dockerfile": "docker/Dockerfile"},
      "image": "nashnet:0.1.0",
      "command": ["player", "-l", "tcp/player3:7453", "-e", "tcp/router:7447", "--no-multicast-scouting"],
      "environment": {"NASHNET_ID": "3", "NASHNET_PEERS": "jammer,recorder,player/2,player/4",
                      "NASHNET_RUN": "demo", "NASHNET_SCENARIO": "/app/scenarios/energy.toml"},
      "depends_on": ["router"]
    },
    "player4": {
      "build": {"context": ".", "dockerfile": "docker/Dockerfile"},
      "image": "nashnet:0.1.0",
      "command": ["player", "-l", "tcp/player4:7454", "-e", "tcp/router:7447", "--no-multicast-scouting"],
      "environment": {"NASHNET_ID": "4", "NASHNET_PEERS": "jammer,recorder,player/3,player/5",
                      "NASHNET_RUN": "demo", "NASHNET_SCENARIO": "/app/scenarios/energy.toml"},
      "depends_on": ["router"]
    },
    "player5": {
      "build": {"context": ".", "dockerfile": "docker/Dockerfile"},
      "image": "nashnet:0.1.0",
      "command": ["player", "-l", "tcp/player5:7455", "-e", "tcp/router:7447", "--no-multicast-scouting"],
      "environment": {"NASHNET_ID": "5", "NASHNET_PEERS": "jammer,recorder,player/1,player/4",
                      "NASHNET_RUN": "demo", "NASHNET_SCENARIO": "/app/scenarios/energy.toml"},
      "depends_on": ["router"]
    },
    "coordinator": {
      "build": {"context": ".", "dockerfile": "docker/Dockerfile"},
      "image": "nashnet:0.1.0",
      "command": ["run", "energy", "--attach", "--run", "demo", "--out", "/runs",
                  "-l", "tcp/coordinator:7450", "-e", "tcp/router:7447", "--no-multicast-scouting"],
      "volumes": ["./runs:/runs"],
      "depends_on": ["router", "recorder", "jammer", "player1", "player2", "player3", "player4", "player5"]
    }
  }
}
