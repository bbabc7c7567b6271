# eava: one image, two commands -- the MuJoCo robot server (`eava sim`) and the control daemon
# (`eava daemon`); the same image also serves the Rerun web viewer (`rerun --serve-web`).
#
#   docker build -f docker/Dockerfile -t eava:local .        # from the repository root
#   docker run --rm eava:local run exp1 --controller ca-eava  # the default CMD: a headless run
#
# Everything is installed at build time from PyPI (wheels of pin, mujoco, eclipse-zenoh,
# rerun-sdk, ...); the robot description and the experiment files ship inside the package, so
# nothing is downloaded when a container runs. See docker/README.md and docker/compose.yaml.

FROM python:3.11.13-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MPLBACKEND=Agg

RUN groupadd --system --gid 10001 eava \
    && useradd --system --uid 10001 --gid eava --create-home --home-dir /home/eava \
        --shell /usr/sbin/nologin eava

# Only what the package needs: no .venv, runs/ or docs/ from the work tree.
WORKDIR /src
COPY pyproject.toml README.md ./
COPY protocol/ protocol/
COPY daemon/ daemon/
COPY sim_server/ sim_server/
COPY dashboards/ dashboards/
COPY experiments/ experiments/
RUN pip install --no-cache-dir . \
    && rm -rf /src

USER 10001:10001
WORKDIR /home/eava
# Build-time warm-up as the runtime user: matplotlib's font cache, the imports' byte code, and
# the Rerun viewer's analytics turned off (a container makes no outbound calls of its own).
RUN python -c "import matplotlib.pyplot, mujoco, pinocchio, zenoh, experiments.runner" \
    && rerun analytics disable \
    && mkdir -p /home/eava/runs

# 7447: Zenoh (robot server); 9090: Rerun web viewer (HTTP); 9876: Rerun gRPC proxy.
EXPOSE 7447 9090 9876

ENTRYPOINT ["eava"]
CMD ["run", "exp1", "--controller", "ca-eava", "--out", "runs/exp1-ca-eava"]
