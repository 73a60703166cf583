# syntax=docker/dockerfile:1
# demsweep: the server and the worker in one image.
#
#   docker build -f deploy/Dockerfile -t demsweep .        # from the repository root
#
# The default command serves on 0.0.0.0:8080 over /data/demsweep.db (a volume); workers run
# the same image with `demsweep worker ...` (see compose.yaml, k8s/).

FROM rust:1-bookworm AS builder
WORKDIR /src
# Everything the build reads: the manifest and lock file, the sources (with the embedded
# font), the migrations (embedded by sqlx::migrate!), jobs/ (the demo sweeps are embedded)
# and benches/ (declared in Cargo.toml, so cargo wants them present).
COPY Cargo.toml Cargo.lock ./
COPY src ./src
COPY migrations ./migrations
COPY jobs ./jobs
COPY benches ./benches
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked --bin demsweep \
    && install -m 0755 target/release/demsweep /usr/local/bin/demsweep

FROM debian:bookworm-slim
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates curl \
    && rm -rf /var/lib/apt/lists/*
RUN groupadd --system --gid 10001 demsweep \
    && useradd --system --uid 10001 --gid demsweep --home-dir /data --shell /usr/sbin/nologin demsweep \
    && mkdir -p /data /cache/beds \
    && chown -R demsweep:demsweep /data /cache
COPY --from=builder /usr/local/bin/demsweep /usr/local/bin/demsweep
# Workers keep settled beds here (mount a volume on /cache/beds to share them).
ENV DEMSWEEP_BED_CACHE=/cache/beds
USER demsweep
WORKDIR /data
VOLUME /data
EXPOSE 8080
# /healthz needs no token; it answers 200 when the database does.
HEALTHCHECK --interval=30s --timeout=5s --start-period=10s --retries=3 \
    CMD ["curl", "-fsS", "http://127.0.0.1:8080/healthz"]
# The server binds to loopback unless told: in a container it has to be told.
CMD ["demsweep", "serve", "--db", "/data/demsweep.db", "--listen", "0.0.0.0:8080"]
