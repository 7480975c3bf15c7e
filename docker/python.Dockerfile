# Every Python service and the router, serving the networks with onnxruntime (no torch, so no CUDA
# libraries). Built by scripts/build-images.sh, which first fetches the serving wheels into
# docker/.wheels with the base's own pip (the machine's pip cache mounted), so this build installs
# offline. BASE_IMAGE: anything with python3 >= 3.11 and its venv module, e.g. the project's
# mmdebstrap base (ltodo-base:bookworm) or a stock python:3.11-slim-bookworm.
ARG BASE_IMAGE=ltodo-base:bookworm

FROM ${BASE_IMAGE} AS deps
COPY docker/.wheels /wheels
RUN python3 -m venv /opt/venv \
 && /opt/venv/bin/pip install --no-cache-dir --no-index --find-links /wheels -r /wheels/requirements.txt -c /wheels/constraints.txt \
 && /opt/venv/bin/pip uninstall -y -q pip \
 && rm -rf /opt/venv/lib/python3*/site-packages/pybullet_data /opt/venv/lib/python3*/site-packages/pybullet_envs \
           /opt/venv/lib/python3*/site-packages/pybullet_examples /opt/venv/lib/python3*/site-packages/pybullet_robots \
 && find /opt/venv -name __pycache__ -prune -exec rm -rf {} +

FROM ${BASE_IMAGE}
# The wheels stay in the first stage: only the installed environment is copied (without
# pybullet's example data and robots, 140 MB the simulator never loads: it has its own assets/).
COPY --from=deps /opt/venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH PYTHONPATH=/opt/ltodo PYTHONUNBUFFERED=1 \
    LTODO_CONNECT=tcp/router:7447 LTODO_RUN_DIR=/var/lib/ltodo \
    LTODO_RUNTIME=onnx
WORKDIR /opt/ltodo
COPY pyproject.toml README.md ./
COPY proto ./proto
COPY ltodo_msgs ./ltodo_msgs
COPY ltodo ./ltodo
COPY services ./services
COPY benchmarks ./benchmarks
COPY models ./models
COPY assets ./assets
# Bindings generated from proto/ by the build, as everywhere; a console script like pip's.
RUN python -m ltodo_msgs \
 && printf '#!/bin/sh\nexec python -m services.cli "$@"\n' > /usr/local/bin/ltodo && chmod +x /usr/local/bin/ltodo \
 && mkdir -p /var/lib/ltodo /recordings
CMD ["ltodo", "--help"]
