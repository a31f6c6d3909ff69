# ROG-Cell service image: CPU-only torch, the simulated cell by default.
#   docker build -t rog-cell .
#   docker run --rm -p 8000:8000 rog-cell
# Mount your own config with -v $PWD/site.yaml:/etc/rog-cell/cell.yaml -e ROG_CELL_CONFIG=/etc/rog-cell/cell.yaml
FROM python:3.11-slim

ARG TORCH_VERSION=2.13.0
ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

WORKDIR /opt/rog-cell

# CPU torch first, from the CPU index, so the project's `torch` requirement is already met and no
# CUDA build is pulled in.
RUN pip install "torch==${TORCH_VERSION}" --index-url "${TORCH_INDEX}"

COPY pyproject.toml README.md ./
COPY rog_cell ./rog_cell
COPY cell ./cell
COPY drivers ./drivers
COPY server ./server
COPY web ./web
COPY config ./config
RUN pip install . && useradd --system --home /var/lib/rog-cell --create-home rogcell

USER rogcell
WORKDIR /var/lib/rog-cell
# Inside a container the service must listen on all interfaces for `-p` to reach it.
ENV ROG_CELL_SERVER__HOST=0.0.0.0
EXPOSE 8000
HEALTHCHECK --interval=30s --timeout=5s CMD python -c "import urllib.request as u; u.urlopen('http://127.0.0.1:8000/api/v1/health', timeout=4)"
CMD ["rog-cell", "serve"]
