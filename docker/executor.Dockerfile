# First draft: builds executor-rs in a Rust toolchain image and runs it on a slim base.
ARG BUILD_IMAGE=rust:1-bookworm
ARG BASE_IMAGE=debian:bookworm-slim
FROM ${BUILD_IMAGE} AS build
WORKDIR /src
COPY proto ./proto
COPY executor-rs ./executor-rs
COPY assets/yumi ./assets/yumi
COPY scripts/cxx-env.sh ./scripts/cxx-env.sh
RUN . scripts/cxx-env.sh && cd executor-rs && cargo build --release --locked
FROM ${BASE_IMAGE}
COPY --from=build /src/executor-rs/target/release/executor-rs /usr/local/bin/executor-rs
ENV LTODO_CONNECT=tcp/router:7447
ENTRYPOINT ["executor-rs", "run"]
