openapi: 3.1.0
info:
  title: cocoa
  description: |-
    Online learning of multi-robot coalitions for concurrent tasks with unknown trait-reward maps.
    Errors are application/problem+json bodies with a stable `type`, the status, a `detail` naming the field, and the `field`.
  license:
    name: Apache-2.0
  version: 0.1.0
paths:
  /healthz:
    get:
      tags:
      - service
      summary: Liveness and database reachability.
      operationId: healthz
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
        '503':
          description: Unavailable
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
  /metrics:
    get:
      tags:
      - service
      summary: 'Prometheus metrics: requests, latencies, suggestion timings.'
      operationId: metrics_text
      responses:
        '200':
          description: OpenMetrics text format
          content:
            application/openmetrics-text: {}
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - read
      - {}
  /openapi.yaml:
    get:
      tags:
      - service
      summary: This document.
      operationId: openapi_document
      responses:
        '200':
          description: OpenAPI 3.1 document
          content:
            application/yaml: {}
  /v1/missions:
    get:
      tags:
      - missions
      summary: Lists missions in id order, paged by `after`.
      operationId: list_missions
      parameters:
      - name: after
        in: query
        description: Only missions with an id above this (a cursor).
        required: false
        schema:
          type: integer
          format: int64
          minimum: 0
      - name: limit
        in: query
        description: At most this many (default 100, at most 1000).
        required: false
        schema:
          type: integer
          format: int64
          maximum: 1000
          minimum: 1
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MissionList'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - read
    post:
      tags:
      - missions
      summary: Creates a mission.
      operationId: create_mission
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CreateMissionBody'
        required: true
      responses:
        '201':
          description: Created
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MissionView'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - write
  /v1/missions/{id}:
    get:
      tags:
      - missions
      summary: One mission.
      operationId: get_mission
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MissionView'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - read
    delete:
      tags:
      - missions
      summary: Deletes a mission and everything it recorded.
      operationId: delete_mission
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      responses:
        '204':
          description: Deleted
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - write
  /v1/missions/{id}/demonstrations:
    get:
      tags:
      - demonstrations
      summary: Lists a mission's demonstrations.
      operationId: list_demonstrations
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DemonstrationList'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - read
    post:
      tags:
      - demonstrations
      summary: |-
        Uploads demonstrations: one JSON object, a JSON array of them, or CSV (`text/csv`; named
        columns `x.<task>.<species>`, `q.<species>.<trait>`, `reward.<task>`, or the reference
        layout `X_sp{s}_task{m}`, `Q_trait{u}_sp{s}`, `score{m}`). A bad row or item rejects the whole
        upload; demonstrations already stored are recognised and not counted twice.
      operationId: upload_demonstrations
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      requestBody:
        description: A demonstration, an array of them, or a CSV body with Content-Type text/csv
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/DemonstrationBody'
        required: true
      responses:
        '201':
          description: Stored
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DemonstrationUploadResult'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - write
    delete:
      tags:
      - demonstrations
      summary: Deletes every demonstration of a mission; the maps are rebuilt without them.
      operationId: delete_demonstrations
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      responses:
        '204':
          description: Deleted
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - write
  /v1/missions/{id}/demonstrations/{demonstration}:
    delete:
      tags:
      - demonstrations
      summary: Deletes one demonstration; the maps are rebuilt without it.
      operationId: delete_demonstration
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      - name: demonstration
        in: path
        required: true
        schema:
          type: integer
          format: int64
      responses:
        '204':
          description: Deleted
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - write
  /v1/missions/{id}/model:
    get:
      tags:
      - missions
      summary: |-
        The trait-reward maps: posterior mean and std at given trait points, and the allocation the
        model believes best now.
      operationId: get_model
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      - name: points
        in: query
        description: |-
          JSON array of trait points, e.g. `[[60,800,80]]`, in raw units (or normalised, see
          `space`); each point is predicted for every task (or only `task`).
        required: false
        schema:
          type: string
      - name: space
        in: query
        description: '`raw` (default) or `normalised`.'
        required: false
        schema:
          type: string
      - name: task
        in: query
        required: false
        schema:
          type: string
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelView'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - read
  /v1/missions/{id}/team:
    put:
      tags:
      - missions
      summary: |-
        Replaces the team composition (counts, species added or removed; same traits). The
        trait-reward maps carry over.
      operationId: put_team
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/TeamBody'
        required: true
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MissionView'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - write
  /v1/missions/{id}/trials:
    get:
      tags:
      - trials
      summary: |-
        Lists trials (paged by `after`, filtered by `status` or `since_revision`); CSV with
        `Accept: text/csv`.
      operationId: list_trials
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      - name: status
        in: query
        description: '`pending`, `completed` or `abandoned`.'
        required: false
        schema:
          type: string
      - name: after
        in: query
        description: Only trials numbered above this (a cursor).
        required: false
        schema:
          type: integer
          format: int64
      - name: since_revision
        in: query
        description: Only trials changed after this mission revision (for polling).
        required: false
        schema:
          type: integer
          format: int64
      - name: limit
        in: query
        description: At most this many (default 100, at most 1000).
        required: false
        schema:
          type: integer
          format: int64
      responses:
        '200':
          description: CSV export
          content:
            text/csv: {}
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - read
    post:
      tags:
      - trials
      summary: |-
        Asks for the next coalition (empty body), or records an externally chosen trial
        (`allocation` and `rewards`). While `max_pending` trials are pending, asking returns the
        oldest of them (200) instead of a new one (201).
      operationId: post_trial
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      requestBody:
        description: Empty to ask; allocation + rewards to record
        content:
          application/json:
            schema:
              oneOf:
              - $ref: '#/components/schemas/TrialRequest'
              - type: 'null'
      responses:
        '200':
          description: The pending trial, again
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TrialView'
        '201':
          description: A new trial
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TrialView'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - write
  /v1/missions/{id}/trials/{number}:
    get:
      tags:
      - trials
      summary: One trial.
      operationId: get_trial
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      - name: number
        in: path
        required: true
        schema:
          type: integer
          format: int64
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TrialView'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - read
  /v1/missions/{id}/trials/{number}/abandon:
    post:
      tags:
      - trials
      summary: 'Abandons a pending trial: its robots are released and it will never be observed.'
      operationId: abandon
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      - name: number
        in: path
        required: true
        schema:
          type: integer
          format: int64
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TrialView'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - write
  /v1/missions/{id}/trials/{number}/observations:
    post:
      tags:
      - trials
      summary: |-
        Posts the observed reward of every task of a pending trial. The same rewards again are a
        no-op; other rewards for a completed trial are a conflict.
      operationId: observe
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: integer
          format: int64
      - name: number
        in: path
        required: true
        schema:
          type: integer
          format: int64
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/ObservationBody'
        required: true
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TrialView'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - write
  /v1/tokens:
    get:
      tags:
      - tokens
      summary: Lists the tokens (never their secrets), with when each was last used.
      operationId: list_tokens
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TokenList'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - admin
    post:
      tags:
      - tokens
      summary: Creates a token; the answer holds its secret, shown this once.
      operationId: create_token
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CreateTokenBody'
        required: true
      responses:
        '201':
          description: Created (the secret is shown once)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/CreatedToken'
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - admin
  /v1/tokens/{name}:
    delete:
      tags:
      - tokens
      summary: Revokes a token by name (revoking it again is a no-op).
      operationId: revoke_token
      parameters:
      - name: name
        in: path
        required: true
        schema:
          type: string
      responses:
        '204':
          description: Revoked
        '400':
          description: 'Invalid path, query or body: the detail names the field.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '401':
          description: 'No token, or one that is malformed, unknown or revoked (`WWW-Authenticate: Bearer`).'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '403':
          description: |-
            The token's scope does not cover the route; for writes also a token limited to missions
            creating one, or a write from another origin (a web page).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '404':
          description: No such mission, trial, demonstration or token.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '408':
          description: The body did not arrive in full within `--body-timeout`.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '409':
          description: Conflict with the current state (e.g. a completed trial, no robot free, a taken name).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '413':
          description: The body, or the number of items in it, is over the limit.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '414':
          description: The request target is over 60 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '415':
          description: The body's `Content-Type` is missing or not accepted.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '421':
          description: The `Host` is not one this daemon serves (see `--allowed-host`).
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '431':
          description: The headers are over 64 KiB.
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
        '503':
          description: 'Busy, past the deadline, or stopping: retry after `Retry-After` seconds.'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/Problem'
      security:
      - bearer:
        - admin
components:
  schemas:
    CreateMissionBody:
      type: object
      description: '`POST /v1/missions`.'
      required:
      - name
      - tasks
      - traits
      - species
      properties:
        constraints:
          type:
          - object
          - 'null'
          description: |-
            Rules every suggestion satisfies. `tasks`: by task name, `min_robots`, `max_robots`,
            `species` (by species name: `min`, `max`; `max` 0 = never on that task) and `min_traits`
            (by trait name: the least raw aggregate the task needs); `deploy_all`: no robot idle.
            Refused (400) when a name is unknown, a minimum is above its maximum, or no allocation of
            the team satisfies the rules together (the error names the rules in conflict). On a team
            too large to enumerate, the rules are an integer program; also refused when tasks times
            species exceed 4096, or when its search neither finds an allowed allocation nor proves
            there is none within 5,000 relaxations.
        horizon:
          type:
          - integer
          - 'null'
          description: Planned number of trials (default 400, 1 to 1,000,000); drives the strategy's schedules.
          maximum: 1000000
          minimum: 1
        max_pending:
          type:
          - integer
          - 'null'
          format: int32
          description: Trials that may be pending at once (default 1, at most 1000); their robots are reserved.
          maximum: 1000
          minimum: 1
        name:
          type: string
          description: 1 to 128 printable characters.
          maxLength: 128
          minLength: 1
        seed:
          type:
          - integer
          - 'null'
          format: int64
          description: 'Seed of every random choice (default: drawn once and stored).'
          minimum: 0
        species:
          type: array
          items:
            $ref: '#/components/schemas/SpeciesBody'
          description: 1 to 256 species.
          maxItems: 256
          minItems: 1
        strategy:
          type:
          - string
          - 'null'
          description: '`allocation-ucb` (default), `cmtab`, `fd`, `ia`, `us` or `random`.'
        strategy_options:
          type:
          - object
          - 'null'
          description: 'The strategy''s options (every constant of it; see the README). Omitted: defaults.'
        tasks:
          type: array
          items:
            type: string
          description: Names of the concurrent tasks (1 to 256).
          maxItems: 256
          minItems: 1
        traits:
          type: array
          items:
            type: string
          description: Names of the traits, in the order of every species' `traits` (1 to 64).
          maxItems: 64
          minItems: 1
      additionalProperties: false
      example:
        horizon: 100
        name: flood-response
        seed: 7
        species:
        - count: 4
          name: drone
          traits:
          - 30.0
          - 40.0
          - 30.0
        - count: 3
          name: rover
          traits:
          - 10.0
          - 400.0
          - 50.0
        strategy: cmtab
        tasks:
        - search
        - debris
        - supply
        traits:
        - speed
        - payload
        - battery
    CreateTokenBody:
      type: object
      description: '`POST /v1/tokens`.'
      required:
      - name
      - scope
      properties:
        missions:
          type:
          - array
          - 'null'
          items:
            type: integer
            format: int64
          description: 'The missions the token is limited to (omitted: every mission).'
        name:
          type: string
          description: 1 to 128 printable characters, unique (revoked tokens keep their names).
          maxLength: 128
          minLength: 1
        scope:
          type: string
          description: '`read`, `write` or `admin`.'
      additionalProperties: false
      example:
        missions:
        - 1
        name: wall-screen
        scope: read
    CreatedToken:
      type: object
      description: 'A token just created, with its secret: shown once, never again.'
      required:
      - token
      - secret
      properties:
        secret:
          type: string
          description: 'Send it as `Authorization: Bearer <secret>`.'
        token:
          $ref: '#/components/schemas/TokenView'
    DemonstrationBody:
      type: object
      description: |-
        A demonstration: a past trial of a team (possibly not the mission's), with the reward of
        every task. Its team is matched to the mission by trait name.
      required:
      - traits
      - species
      - allocation
      - rewards
      properties:
        allocation:
          type: array
          items:
            type: array
            items:
              type: integer
              format: int32
              minimum: 0
          description: Rows = the mission's tasks in order, columns = the demonstration's species.
        rewards:
          type: array
          items:
            $ref: '#/components/schemas/Reward'
          description: The observed reward of every task.
        species:
          type: array
          items:
            $ref: '#/components/schemas/SpeciesBody'
        traits:
          type: array
          items:
            type: string
          description: Trait names of the demonstration's team, in the order of its species' `traits`.
      additionalProperties: false
      example:
        allocation:
        - - 2
          - 0
        - - 1
          - 1
        - - 1
          - 1
        rewards:
        - 4.5
        - 7.0
        - 6.25
        species:
        - count: 5
          name: old-drone
          traits:
          - 28.0
          - 35.0
          - 32.0
        - count: 2
          name: old-rover
          traits:
          - 12.0
          - 380.0
          - 45.0
        traits:
        - speed
        - payload
        - battery
    DemonstrationList:
      type: object
      required:
      - demonstrations
      properties:
        demonstrations:
          type: array
          items:
            $ref: '#/components/schemas/StoredDemonstration'
    DemonstrationUploadResult:
      type: object
      description: What an upload did.
      required:
      - added
      - duplicates
      - total
      properties:
        added:
          type: integer
          minimum: 0
        duplicates:
          type: integer
          description: Demonstrations of the upload already stored (or repeated in it), not counted again.
          minimum: 0
        total:
          type: integer
          description: Demonstrations the mission now has.
          minimum: 0
    Health:
      type: object
      required:
      - status
      - version
      properties:
        status:
          type: string
          example: ok
        version:
          type: string
    MissionList:
      type: object
      required:
      - missions
      properties:
        missions:
          type: array
          items:
            $ref: '#/components/schemas/MissionSummary'
        next_after:
          type:
          - integer
          - 'null'
          format: int64
          description: Pass as `after` for the next page; absent on the last page.
    MissionSummary:
      type: object
      description: One line of the mission list.
      required:
      - id
      - name
      - strategy
      - robots
      - horizon
      - trials_completed
      - revision
      - updated_at
      properties:
        best_total:
          type:
          - number
          - 'null'
          format: double
        horizon:
          type: integer
          format: int64
        id:
          type: integer
          format: int64
        name:
          type: string
        revision:
          type: integer
          format: int64
        robots:
          type: integer
          format: int64
          minimum: 0
        strategy:
          type: string
        trials_completed:
          type: integer
          format: int64
        updated_at:
          type: string
    MissionView:
      type: object
      description: A mission.
      required:
      - id
      - name
      - tasks
      - traits
      - strategy
      - strategy_options
      - horizon
      - max_pending
      - seed
      - team
      - teams
      - trials_completed
      - revision
      - created_at
      - updated_at
      properties:
        best_total:
          type:
          - number
          - 'null'
          format: double
        constraints:
          type:
          - object
          - 'null'
          description: 'The rules every suggestion satisfies (absent: none).'
        created_at:
          type: string
        horizon:
          type: integer
          format: int64
        id:
          type: integer
          format: int64
        max_pending:
          type: integer
          format: int64
        name:
          type: string
        revision:
          type: integer
          format: int64
          description: Bumped by every change to the mission; pass it as `since_revision` to poll cheaply.
        seed:
          type: integer
          format: int64
          minimum: 0
        strategy:
          type: string
        strategy_options:
          type: object
        tasks:
          type: array
          items:
            type: string
        team:
          $ref: '#/components/schemas/TeamView'
        teams:
          type: array
          items:
            $ref: '#/components/schemas/TeamView'
          description: Every team the mission has had, oldest first.
        traits:
          type: array
          items:
            type: string
        trials_completed:
          type: integer
          format: int64
        updated_at:
          type: string
    ModelView:
      type: object
      description: What the model believes now.
      required:
      - traits
      - tasks
      properties:
        best_allocation:
          type:
          - array
          - 'null'
          items:
            type: array
            items:
              type: integer
              format: int32
              minimum: 0
          description: |-
            The allocation with the highest predicted total (sum of posterior means): exact when a
            task's species box has at most 20,000 rows, else a local optimum by robot transfers.
        best_predicted_total:
          type:
          - number
          - 'null'
          format: double
        tasks:
          type: array
          items:
            $ref: '#/components/schemas/TaskModel'
        traits:
          type: array
          items:
            type: string
          description: The traits the maps are over (those some robot has), in order.
    ObservationBody:
      type: object
      description: '`POST /v1/missions/{id}/trials/{number}/observations`.'
      required:
      - rewards
      properties:
        rewards:
          $ref: '#/components/schemas/Rewards'
          description: |-
            The observed reward of every task: an array in task order, or an object by task name;
            each between -1e15 and 1e15.
      additionalProperties: false
      example:
        rewards:
          debris: 8.0
          search: 12.5
          supply: 3.25
    Problem:
      type: object
      description: The body of every error response (RFC 9457 problem details).
      required:
      - type
      - title
      - status
      - detail
      properties:
        detail:
          type: string
          description: What is wrong, naming the field.
        field:
          type:
          - string
          - 'null'
          description: The offending field (a path such as `species[1].traits[0]`), when there is one.
        status:
          type: integer
          format: int32
          minimum: 0
        title:
          type: string
        type:
          type: string
          description: Stable machine-readable kind, e.g. `/problems/invalid-request`.
    Reward:
      type: number
      format: double
      description: 'A task reward, in any unit: between -1e15 and 1e15.'
      maximum: 1000000000000000
      minimum: -1000000000000000
    Rewards:
      oneOf:
      - type: array
        items:
          type: number
          format: double
          description: A task's reward.
          maximum: 1000000000000000
          minimum: -1000000000000000
      - type: object
        additionalProperties:
          type: number
          format: double
          description: A task's reward.
          maximum: 1000000000000000
          minimum: -1000000000000000
      description: 'Per task: an array in task order, or an object by task name.'
    SpeciesBody:
      type: object
      description: 'A species of robot: how many, and each robot''s trait values (in the mission''s trait order).'
      required:
      - name
      - count
      - traits
      properties:
        count:
          type: integer
          format: int32
          description: At most 1,000,000 robots.
          example: 3
          maximum: 1000000
          minimum: 0
        name:
          type: string
          description: 1 to 128 printable characters.
          example: drone
          maxLength: 128
          minLength: 1
        traits:
          type: array
          items:
            $ref: '#/components/schemas/TraitValue'
          description: 'One per trait: 0, or between 1e-9 and 1e12.'
          example:
          - 30.0
          - 400.0
          - 40.0
          maxItems: 64
      additionalProperties: false
    StoredDemonstration:
      type: object
      required:
      - id
      - created_at
      - demonstration
      properties:
        created_at:
          type: string
        demonstration:
          $ref: '#/components/schemas/DemonstrationBody'
        id:
          type: integer
          format: int64
    TaskCoalition:
      type: object
      description: Robots of one task, by species name.
      required:
      - task
      - robots
      - traits
      - predicted_mean
      - predicted_std
      properties:
        predicted_mean:
          type: number
          format: double
          description: The model's prediction of this task's reward when the trial was proposed.
        predicted_std:
          type: number
          format: double
        reward:
          type:
          - number
          - 'null'
          format: double
          description: The observed reward, once completed.
        robots:
          type: object
        task:
          type: string
        traits:
          type: object
          description: Trait aggregate of the coalition, by trait name (raw units).
    TaskModel:
      type: object
      description: The posterior of one task's trait-reward map.
      required:
      - task
      - observations
      - signal_variance
      - length_scales
      - noise_variance
      - mean
      - std
      properties:
        length_scales:
          type: array
          items:
            type: number
            format: double
        mean:
          type: array
          items:
            type: number
            format: double
          description: Mean and std at each requested point (normalised trait space underneath).
        noise_variance:
          type: number
          format: double
        observations:
          type: integer
          minimum: 0
        signal_variance:
          type: number
          format: double
        std:
          type: array
          items:
            type: number
            format: double
        task:
          type: string
    TeamBody:
      type: object
      description: '`PUT /v1/missions/{id}/team`.'
      required:
      - species
      properties:
        constraints:
          type:
          - object
          - 'null'
          description: |-
            New rules with the new team (as at creation); omitted: the mission's rules, which must
            still resolve and admit an allocation with the new team.
        species:
          type: array
          items:
            $ref: '#/components/schemas/SpeciesBody'
      additionalProperties: false
      example:
        species:
        - count: 2
          name: drone
          traits:
          - 30.0
          - 40.0
          - 30.0
        - count: 5
          name: rover
          traits:
          - 10.0
          - 400.0
          - 50.0
    TeamView:
      type: object
      description: A team composition.
      required:
      - version
      - first_trial
      - species
      - created_at
      properties:
        created_at:
          type: string
        first_trial:
          type: integer
          format: int64
          description: Number of the first trial run with this team.
        species:
          type: array
          items:
            $ref: '#/components/schemas/SpeciesBody'
        version:
          type: integer
          format: int64
    TokenList:
      type: object
      required:
      - tokens
      properties:
        tokens:
          type: array
          items:
            $ref: '#/components/schemas/TokenView'
    TokenView:
      type: object
      description: A token (never its secret).
      required:
      - name
      - scope
      - created_at
      properties:
        created_at:
          type: string
        last_used_at:
          type:
          - string
          - 'null'
          description: When it was last used (written at most once a minute).
        missions:
          type:
          - array
          - 'null'
          items:
            type: integer
            format: int64
          description: 'The missions it is limited to; absent: every mission.'
        name:
          type: string
        revoked_at:
          type:
          - string
          - 'null'
        scope:
          type: string
    TraitValue:
      type: number
      format: double
      description: 'A trait value of one robot: 0, or between 1e-9 and 1e12.'
      maximum: 1000000000000
      minimum: 0
    TrialPage:
      type: object
      description: A page of trials.
      required:
      - trials
      - revision
      properties:
        next_after:
          type:
          - integer
          - 'null'
          format: int64
          description: Pass as `after` for the next page; absent on the last page.
        revision:
          type: integer
          format: int64
          description: The mission's revision when the page was read.
        trials:
          type: array
          items:
            $ref: '#/components/schemas/TrialView'
    TrialRequest:
      type: object
      description: |-
        `POST /v1/missions/{id}/trials`: empty (or `{}`) to ask for the next coalition; with
        `allocation` and `rewards` to record a trial chosen outside the service.
      properties:
        allocation:
          type:
          - array
          - 'null'
          items:
            type: array
            items:
              type: integer
              format: int32
              minimum: 0
          description: Rows = tasks, columns = species.
        rewards:
          oneOf:
          - $ref: '#/components/schemas/Rewards'
            description: Per task, in task order or by task name; each between -1e15 and 1e15.
          - type: 'null'
      additionalProperties: false
      example: {}
    TrialView:
      type: object
      description: 'A trial: a coalition deployed (or to deploy) and what it earned.'
      required:
      - number
      - status
      - source
      - team_version
      - coalition
      - allocation
      - aggregate
      - reason
      - revision
      - created_at
      properties:
        aggregate:
          type: array
          items:
            type: array
            items:
              type: number
              format: double
          description: 'Trait aggregates: rows = tasks, columns = traits (raw units).'
        allocation:
          type: array
          items:
            type: array
            items:
              type: integer
              format: int32
              minimum: 0
          description: 'The allocation as a matrix: rows = tasks, columns = species of the trial''s team.'
        coalition:
          type: array
          items:
            $ref: '#/components/schemas/TaskCoalition'
        completed_at:
          type:
          - string
          - 'null'
        created_at:
          type: string
        number:
          type: integer
          format: int64
        reason:
          type: string
        revision:
          type: integer
          format: int64
        rewards:
          type:
          - array
          - 'null'
          items:
            type: number
            format: double
        source:
          type: string
          description: '`suggested` by the service or `external` (chosen by the caller).'
        status:
          type: string
          description: '`pending`, `completed` or `abandoned`.'
        target:
          type:
          - array
          - 'null'
          items:
            type: array
            items:
              type: number
              format: double
          description: The normalised target the strategy projected, if it had one.
        team_version:
          type: integer
          format: int64
        total:
          type:
          - number
          - 'null'
          format: double
        violations:
          type: array
          items:
            type: string
          description: |-
            The mission's rules this trial's allocation breaks (by path, e.g.
            `constraints.tasks.debris.min_robots`), as checked when it was recorded: only an
            external trial can break them.
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: 'An API token (`cocoa token create`): read, write or admin scope, optionally limited to missions'
tags:
- name: missions
  description: Missions, their teams and their models
- name: trials
  description: Ask for coalitions, post observed rewards
- name: demonstrations
  description: Past trials of possibly other teams that warm-start the maps
- name: service
  description: Health, metrics, this document
- name: tokens
  description: API tokens (admin scope)
