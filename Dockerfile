# syntax=docker/dockerfile:1
# Multi-stage build: compile in the Rust image, run from a slim Debian image as a non-root user.

FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
# The dashboard embeds uPlot and three.js from npm (web/package-lock.json) at build time.
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends nodejs npm && rm -rf /var/lib/apt/lists/*
COPY web/package.json web/package-lock.json web/
RUN npm ci --prefix web --omit=dev --no-audit --no-fund
# Dependencies first, so that source edits do not rebuild them.
COPY Cargo.toml Cargo.lock rustfmt.toml build.rs ./
COPY crates/torquelab-core/Cargo.toml crates/torquelab-core/
# The workspace's other member, the documentation tasks (`cargo xtask`), is not in the image:
# a stub lets cargo read the workspace.
COPY xtask/Cargo.toml xtask/
RUN mkdir -p src benches crates/torquelab-core/src xtask/src && echo 'fn main() {}' > src/main.rs && echo '' > src/lib.rs \
    && echo '' > crates/torquelab-core/src/lib.rs && echo 'fn main() {}' > xtask/src/main.rs \
    && for b in simulate service sweep_efficiency cluster tuning cost study; do echo 'fn main() {}' > benches/$b.rs; done \
    && cargo build --profile dist --locked --bin torquelab && rm -rf src benches crates/torquelab-core/src
COPY crates crates
COPY src src
COPY benches benches
COPY web web
COPY migrations migrations
RUN touch src/main.rs src/lib.rs crates/torquelab-core/src/lib.rs && cargo build --profile dist --locked --bin torquelab

FROM debian:bookworm-slim AS runtime
# CA certificates: `torquelab sweep --server https://...` verifies with the system's roots.
RUN apt-get update -qq && apt-get install -y -qq --no-install-recommends ca-certificates \
    && rm -rf /var/lib/apt/lists/*
RUN useradd --system --uid 10001 --user-group --home-dir /data --shell /usr/sbin/nologin torquelab \
    && mkdir -p /data && chown torquelab:torquelab /data
COPY --from=build /src/target/dist/torquelab /usr/local/bin/torquelab
USER torquelab
WORKDIR /data
# The job database (SQLite, torquelab.db) lives here.
VOLUME ["/data"]
ENV TORQUELAB_LISTEN=0.0.0.0:8080 \
    TORQUELAB_DATA_DIR=/data \
    TORQUELAB_LOG=info
EXPOSE 8080
HEALTHCHECK --interval=15s --timeout=5s --start-period=5s --retries=3 \
    CMD ["torquelab", "healthcheck", "--url", "http://127.0.0.1:8080"]
STOPSIGNAL SIGTERM
ENTRYPOINT ["torquelab"]
CMD ["serve"]
