# Two cocoa daemons on one PostgreSQL database behind nginx: any daemon serves any mission, and
# nginx sends every request of one mission to the same daemon while it is up (its engine stays
# warm there; on failure the other daemon takes the mission over from the database).
#
#   docker compose up -d postgres
#   docker compose run --rm cocoa-a token create --name admin --scope admin   # prints the secret once
#   docker compose up -d
#   curl -H "Authorization: Bearer <secret>" http://localhost:8080/v1/missions
#
# Not run here (the machines this was written on have no container engine): check it on yours
# before relying on it. See the README, "Several daemons on PostgreSQL".
services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: cocoa
      POSTGRES_PASSWORD: cocoa
      POSTGRES_DB: cocoa
    volumes:
      - cocoa-postgres:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U cocoa -d cocoa"]
      interval: 2s
      timeout: 2s
      retries: 30

  cocoa-a: &cocoa
    build: .
    image: cocoa
    environment:
      COCOA_ADDR: 0.0.0.0:8080
      COCOA_DB: postgres://cocoa:cocoa@postgres:5432/cocoa
      # Writes in flight hold a connection each, from the mission's lock to the commit; two
      # daemons x 32 stays below PostgreSQL's default max_connections (100).
      COCOA_DB_MAX_CONNECTIONS: "32"
      # The name clients reach the daemons by through the proxy, besides localhost.
      COCOA_ALLOWED_HOSTS: cocoa.example.org
      COCOA_LOG_FORMAT: json
    depends_on:
      postgres:
        condition: service_healthy
    # The daemon refuses 0.0.0.0 until the database holds a token; it starts once one exists.
    restart: unless-stopped
    # The engine runs one job per core it sees: give each daemon cores of its own.
    cpus: 2

  cocoa-b:
    <<: *cocoa

  proxy:
    image: nginx:1.27
    volumes:
      - ./deploy/nginx.conf:/etc/nginx/nginx.conf:ro
    ports:
      - "8080:8080"
    depends_on:
      - cocoa-a
      - cocoa-b

volumes:
  cocoa-postgres:
