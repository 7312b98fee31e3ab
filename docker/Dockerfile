# The one image of every nashnet service in docker-compose.yml (router, jammer, recorder,
# players, coordinator): the package in a venv, `nashnet` as the entrypoint. From the repository root:
#   docker build -f docker/Dockerfile -t nashnet:0.1.0 .
# BASE: the official image by default; machines that cannot pull pass a local one
# (docker/base-image.sh). OFFLINE=1: install only from docker/wheels (docker/wheelhouse.sh),
# for air-gapped machines and for TLS-intercepting proxies a container does not trust.
ARG BASE=python:3.11-slim-bookworm

# stage 1: every wheel the image needs, nashnet's own built from this source (set apart, and the
# others' times reset, so that a change of the source alone leaves the next stage cached)
FROM ${BASE} AS wheels
ARG OFFLINE=0
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
COPY docker/wheels/ /wheelhouse/
COPY pyproject.toml README.md /src/
COPY nashnet /src/nashnet
COPY agents /src/agents
COPY attacker /src/attacker
COPY recorder /src/recorder
COPY display /src/display
RUN python3 -m venv /venv \
 && if [ "$OFFLINE" = 1 ]; then set -- --no-index; else set --; fi \
 && /venv/bin/pip wheel -q "$@" --find-links /wheelhouse -w /wheels /src \
 && mkdir /self && mv /wheels/nashnet-*.whl /self/ \
 && touch -d @0 /wheels/*

# stage 2: the dependencies in a venv (a stage of its own, so the wheels stay out of the image)
FROM ${BASE} AS venv
ENV PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
COPY --from=wheels /wheels /tmp/wheels
RUN python3 -m venv /opt/nashnet && /opt/nashnet/bin/pip install -q --no-index /tmp/wheels/*.whl

# the image: that venv (one layer, cached while the dependencies do not change), then nashnet
FROM ${BASE}
ENV PYTHONUNBUFFERED=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PATH=/opt/nashnet/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin
COPY --from=venv /opt/nashnet /opt/nashnet
COPY --from=wheels /self /tmp/self
# /app/scenarios: the bundled scenarios (NASHNET_SCENARIO of the compose services)
RUN pip install -q --no-index --no-deps /tmp/self/*.whl \
 && rm -rf /tmp/self \
 && mkdir -p /app /runs \
 && ln -s "$(python -c 'import nashnet, os; print(os.path.dirname(nashnet.__file__))')/scenarios" /app/scenarios
WORKDIR /app
ENTRYPOINT ["nashnet"]
CMD ["--help"]
