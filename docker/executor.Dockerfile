# The executor: the release binary scripts/build-images.sh copies into docker/.bin (the build
# scripts/setup.sh makes; it embeds assets/ and needs only libc, libgcc and libstdc++ at run time).
# BASE_IMAGE: the project's ltodo-runtime:bookworm (mmdebstrap, ~15 MB) or a stock
# debian:bookworm-slim; its glibc must be at least the build machine's.
ARG BASE_IMAGE=ltodo-runtime:bookworm
FROM ${BASE_IMAGE}
COPY docker/.bin/executor-rs /usr/local/bin/executor-rs
ENV LTODO_CONNECT=tcp/router:7447
ENTRYPOINT ["/usr/local/bin/executor-rs"]
CMD ["run"]
