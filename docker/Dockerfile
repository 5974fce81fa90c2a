# skytrack's images: one recipe, three targets built by docker/compose.yaml.
#   sitl  : the simulated F450 behind its PX4-compatible MAVLink endpoint, camera on Zenoh
#   agent : the companion computer (tracker + flight policy), MAVLink and Zenoh only
#   train : skytrack with its training extra (Ray, TensorBoard): Ray head, workers and the learner
# Everything is installed from docker/wheels (made by docker/wheelhouse.sh): no network at build time.
ARG BASE_IMAGE=python:3.11-slim-bookworm

FROM ${BASE_IMAGE} AS install
COPY docker/wheels /wheels
RUN python3 -m venv /opt/skytrack \
 && /opt/skytrack/bin/pip install --no-index --find-links /wheels --no-cache-dir --disable-pip-version-check skytrack

FROM ${BASE_IMAGE} AS runtime
COPY --from=install /opt/skytrack /opt/skytrack
ENV PATH=/opt/skytrack/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    MAVLINK20=1 \
    SKYTRACK_RUN_DIR=/runs
WORKDIR /runs
VOLUME /runs

FROM runtime AS sitl
# ground station 18570/udp, offboard API 14580/udp, onboard payload 14280/udp, TCP 5760, Zenoh 7447
EXPOSE 18570/udp 14580/udp 14280/udp 5760/tcp 7447/tcp
ENV SKYTRACK_PARAMS_FILE=/runs/params.json \
    SKYTRACK_MAVLINK__BIND_HOST=0.0.0.0 \
    SKYTRACK_ZENOH__LISTEN='["tcp/0.0.0.0:7447"]'
HEALTHCHECK --interval=2s --timeout=6s --start-period=120s --retries=3 CMD ["skytrack", "health", "sitl"]
ENTRYPOINT ["skytrack", "sitl"]

FROM runtime AS agent
ENV SKYTRACK_AGENT_STATUS_FILE=/runs/agent-status.json \
    SKYTRACK_AGENT_MAVLINK=udpout:sitl:14280 \
    SKYTRACK_ZENOH_CONNECT=tcp/sitl:7447
HEALTHCHECK --interval=2s --timeout=5s --start-period=120s --retries=3 CMD ["skytrack", "health", "agent"]
ENTRYPOINT ["skytrack", "agent"]

FROM ${BASE_IMAGE} AS train-install
COPY docker/wheels /wheels
RUN python3 -m venv /opt/skytrack \
 && /opt/skytrack/bin/pip install --no-index --find-links /wheels --no-cache-dir --disable-pip-version-check 'skytrack[train]'

FROM ${BASE_IMAGE} AS train
COPY --from=train-install /opt/skytrack /opt/skytrack
ENV PATH=/opt/skytrack/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    RAY_DISABLE_USAGE_STATS=1 \
    SKYTRACK_RUN_DIR=/runs
WORKDIR /runs
VOLUME /runs
