# hdagap in a container, set up the README's way (the same steps as .ci/run, without the tests):
# a Python 3.11 virtual environment, `pip install -e .`, then `python -m hdagap_bringup`.
#
#   docker build -f docker/Dockerfile -t hdagap .
#   docker run --rm -v "$PWD/runs:/hdagap/runs" hdagap            # one episode, recorded
#   docker run --rm hdagap bench --scenario paper-20 --episodes 10 --seed 0
FROM python:3.11-slim-bookworm

WORKDIR /hdagap
COPY pyproject.toml README.md ./
COPY src ./src
RUN python -m venv .venv \
    && .venv/bin/python -m pip install --quiet --upgrade pip \
    && .venv/bin/python -m pip install --quiet -e .

# The venv's python first, as `. .venv/bin/activate` would have it.
ENV VIRTUAL_ENV=/hdagap/.venv \
    PATH=/hdagap/.venv/bin:$PATH \
    PYTHONUNBUFFERED=1

# Run folders (MCAP, parameters, logs, result) land here: mount it to keep them.
VOLUME /hdagap/runs

ENTRYPOINT ["python", "-m", "hdagap_bringup"]
