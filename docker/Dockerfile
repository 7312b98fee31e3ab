# The nashnet image of docker-compose.yml: the package (with its bundled scenarios) and the
# repository's scenarios/ at /app/scenarios; every service runs one `nashnet` command.
#   docker build -f docker/Dockerfile -t nashnet .        (from the repository root)
FROM python:3.11-slim

# the Zenoh the router image runs too (docker-compose.yml: eclipse/zenoh:<same version>)
ARG ZENOH_VERSION=1.10.2

ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /app
COPY pyproject.toml README.md ./
COPY nashnet ./nashnet
COPY agents ./agents
COPY attacker ./attacker
COPY recorder ./recorder
COPY scenarios ./scenarios
RUN pip install . "eclipse-zenoh==${ZENOH_VERSION}"

ENTRYPOINT ["nashnet"]
CMD ["--help"]
