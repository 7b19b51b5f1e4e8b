# The live demo in a container: a wheel install (not editable) with the numba
# kernels compiled at build time, serving 0.0.0.0:8080.
#
#   docker build -t hqp-surgery . && docker run --rm -p 8080:8080 hqp-surgery
#   # where the engine has no bridge network (the server binds the host's interfaces):
#   docker build --network host -t hqp-surgery .
#   docker run --rm --network host -e HQP_HOST=127.0.0.1 -e HQP_PORT=8080 hqp-surgery
#
# Layers: the dependency list is read from pyproject.toml into requirements.txt
# and installed before any source is copied; its layer is rebuilt only when that
# list changes, so a source edit (or another pyproject.toml edit) rebuilds only
# the wheel, its install and the kernel cache.  tests/project/test_docker.py builds and
# runs this image.

# ---- [project] dependencies of pyproject.toml (this stage is not part of the image)
FROM python:3.11-slim AS requirements
COPY pyproject.toml /src/pyproject.toml
RUN python -c "import tomllib; \
deps = tomllib.load(open('/src/pyproject.toml', 'rb'))['project']['dependencies']; \
open('/requirements.txt', 'w').write(''.join(d + chr(10) for d in deps))"

# ---- the wheel, built from the source (not part of the image either)
FROM python:3.11-slim AS wheel
COPY . /src
RUN python -m pip wheel --no-cache-dir --no-deps --wheel-dir /wheels /src

# ---- the image
FROM python:3.11-slim

# OpenMP runtime: pinocchio's and coal's wheels link libgomp, which slim Debian
# images do not carry.
RUN apt-get update \
    && apt-get install -y --no-install-recommends libgomp1 \
    && rm -rf /var/lib/apt/lists/*

RUN useradd --create-home --uid 1000 surgeon
USER surgeon
WORKDIR /home/surgeon
ENV VIRTUAL_ENV=/home/surgeon/venv \
    PATH=/home/surgeon/venv/bin:$PATH \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1
RUN python -m venv "$VIRTUAL_ENV"

# The dependencies, in their own layer (cached while requirements.txt is unchanged).
COPY --from=requirements /requirements.txt /home/surgeon/requirements.txt
RUN pip install -r /home/surgeon/requirements.txt

# The package itself, then every kernel compiled into ~/.cache (the runtime
# user's cache, keyed by the installed sources; see docs/design.md).
COPY --from=wheel --chown=surgeon:surgeon /wheels /home/surgeon/wheels
RUN pip install --no-deps /home/surgeon/wheels/*.whl \
    && rm -rf /home/surgeon/wheels \
    && python -m app compile

# Inside the container the server listens on all interfaces to be reachable
# through -p; HQP_HOST / HQP_PORT (or --host / --port) change that.
ENV HQP_HOST=0.0.0.0 \
    HQP_PORT=8080
EXPOSE 8080
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('HQP_PORT', '8080') + '/', timeout=2)"]
CMD ["python", "-m", "app"]
