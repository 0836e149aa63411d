# Guardian for the onboard (companion) computer. Build for arm64 too:
#   docker buildx build --platform linux/amd64,linux/arm64 -t guardian .
FROM python:3.11-slim-bookworm

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1

RUN groupadd --system --gid 10001 guardian \
    && useradd --system --uid 10001 --gid guardian --create-home guardian

WORKDIR /opt/guardian
COPY pyproject.toml README.md ./
COPY companion ./companion
COPY sitl ./sitl
COPY missions ./missions
RUN pip install --no-cache-dir . \
    && python -c "import companion.core.step"

USER 10001:10001
WORKDIR /home/guardian
ENTRYPOINT ["guardian"]
CMD ["--help"]
