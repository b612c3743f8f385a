# Build stage: compile the release binary with the committed lock file.
# Every file the build reads is copied here, and only those: .ci/run builds the crate from
# exactly what these COPY lines name (keep it that way when adding an include_str! or the like).
FROM rust:1.95-bookworm AS build
WORKDIR /src
COPY Cargo.toml Cargo.lock build.rs ./
COPY src ./src
# The workspace's other member (the benchmarks): cargo reads its manifest; only cocoa is built.
COPY bench ./bench
COPY migrations ./migrations
# Embedded in the binary: the dashboard (include_str!) and the paper's problems (the default
# of `cocoa demos` and `cocoa simulate`).
COPY assets ./assets
COPY data/paper-problems.json ./data/paper-problems.json
RUN cargo build --release --locked --bin cocoa

# Runtime stage: the binary alone on a slim base; the database lives on a volume.
FROM debian:bookworm-slim
RUN useradd --system --create-home --home-dir /var/lib/cocoa cocoa
COPY --from=build /src/target/release/cocoa /usr/local/bin/cocoa
USER cocoa
WORKDIR /var/lib/cocoa
VOLUME ["/var/lib/cocoa"]
# On 0.0.0.0 the daemon serves only once the database holds a token: create one first with
#   docker run --rm -v cocoa-data:/var/lib/cocoa cocoa token create --name admin --scope admin
ENV COCOA_ADDR=0.0.0.0:8080 COCOA_DB=/var/lib/cocoa/cocoa.db
EXPOSE 8080
ENTRYPOINT ["cocoa"]
CMD ["serve"]
