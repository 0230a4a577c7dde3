# Container image for a lifemap node (build with any OCI builder; not exercised in CI here).
FROM rust:1.95-slim-bookworm AS build
WORKDIR /src
COPY . .
RUN cargo build --release --locked

FROM debian:bookworm-slim
RUN useradd --system --home /var/lib/lifemap lifemap && mkdir -p /var/lib/lifemap \
    && chown lifemap /var/lib/lifemap
COPY --from=build /src/target/release/lifemap /usr/local/bin/lifemap
USER lifemap
ENV LIFEMAP_DB=/var/lib/lifemap/lifemap.db LIFEMAP_LISTEN=0.0.0.0:7878
EXPOSE 7878
VOLUME /var/lib/lifemap
STOPSIGNAL SIGTERM
ENTRYPOINT ["/usr/local/bin/lifemap", "serve"]
