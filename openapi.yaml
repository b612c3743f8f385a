openapi: 3.1.0
info:
  title: cocoa
  version: 0.1.0
  description: >
    Online learning of multi-robot coalitions for concurrent tasks with unknown
    trait-reward maps. This document is the contract of the daemon started by `cocoa serve`.
paths:
  /healthz:
    get:
      operationId: healthz
      summary: Liveness and database reachability.
      responses:
        "200":
          description: The daemon is up and its database answers.
          content:
            application/json:
              schema:
                type: object
                required: [status, version]
                properties:
                  status: { type: string, enum: [ok] }
                  version: { type: string }
              example: { status: ok, version: 0.1.0 }
        "503":
          description: The database does not answer.
          content:
            application/json:
              schema:
                type: object
                required: [status, reason]
                properties:
                  status: { type: string, enum: [unavailable] }
                  reason: { type: string }
