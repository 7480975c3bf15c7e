# First draft (the docker issue makes it real): one image for every Python service.
# BASE_IMAGE is a build argument so users can pick a stock python:3.11 image; on machines without a
# registry, build a Debian base with mmdebstrap and `docker import` it, then pass its tag here.
ARG BASE_IMAGE=python:3.11-slim-bookworm
FROM ${BASE_IMAGE}
WORKDIR /opt/ltodo
COPY pyproject.toml README.md ./
COPY proto ./proto
COPY ltodo ./ltodo
COPY ltodo_msgs ./ltodo_msgs
COPY services ./services
COPY benchmarks ./benchmarks
RUN python -m pip install --no-cache-dir -e . && python -m ltodo_msgs
ENV LTODO_CONNECT=tcp/router:7447
ENTRYPOINT ["python", "-m"]
