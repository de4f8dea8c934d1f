openapi: 3.1.0
info:
  title: l2rsi
  description: LiDAR place recognition against remote-sensing semantic maps (L2RSI).
  license:
    name: Apache-2.0
    identifier: Apache-2.0
  version: 0.1.0
servers:
- url: /
  description: this server
paths:
  /livez:
    get:
      tags:
      - health
      operationId: getLiveness
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
      security: []
  /metrics:
    get:
      tags:
      - metrics
      summary: |-
        Prometheus metrics: request counts and latencies, stage latencies, active sessions and
        submaps per map (read from the database at scrape time, so every replica reports the same),
        build info.
      operationId: getMetrics
      responses:
        '200':
          description: ''
          content:
            text/plain:
              schema:
                type: string
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
      security: []
  /readyz:
    get:
      tags:
      - health
      summary: Ready when the database answers; the model and maps were loaded at start-up.
      operationId: getReadiness
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Readiness'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
      security: []
  /v1/bev:
    post:
      tags:
      - localize
      summary: |-
        The north-up BEV of an uploaded point-cloud submap, as a PNG (multipart: `cloud`, optional
        `labels`, and a `query` JSON part with the heading and format).
      operationId: renderBev
      parameters:
      - name: render
        in: query
        description: '`index` (default: 8-bit class indices) or `color` (palette in the README).'
        required: false
        schema:
          type: string
      requestBody:
        content:
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/BevForm'
            example:
              cloud: (000001.bin)
              labels: (000001.label)
              query:
                format: kitti
                yaw: 0.7
            encoding:
              query:
                contentType: application/json
        required: true
      responses:
        '200':
          description: class-index or coloured PNG
          headers:
            x-l2rsi-bev-stats:
              schema:
                type: string
              description: what became of the points
          content:
            image/png:
              schema:
                type: string
                format: binary
        '400':
          description: Malformed body (not JSON, not multipart)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: The body, an image or a point cloud exceeds its limit
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: Unsupported content type
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: A parameter or the body is well-formed but invalid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/jobs:
    get:
      tags:
      - maps
      summary: The newest import jobs (running ones and those that ended), newest first.
      operationId: listJobs
      parameters:
      - name: limit
        in: query
        description: Most jobs to list (1–200), newest first.
        required: false
        schema:
          type: integer
          format: int32
          maximum: 200
          minimum: 1
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobList'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: A parameter or the body is well-formed but invalid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
      security:
      - bearer: []
  /v1/jobs/{id}:
    get:
      tags:
      - maps
      summary: 'One import job: state, progress (submaps embedded / total) and, if it failed, why.'
      operationId: getJob
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ImportJob'
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: No such map, session, key or tile
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
      security:
      - bearer: []
  /v1/keys:
    get:
      tags:
      - keys
      summary: Every key, revoked ones included (never a secret).
      operationId: listKeys
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/KeyList'
        '401':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
      security:
      - bearer: []
    post:
      tags:
      - keys
      summary: A new key; its secret is in this answer only.
      operationId: createKey
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CreateKey'
            example:
              name: fleet-eu
              scopes:
              - query
              - read
        required: true
      responses:
        '201':
          description: ''
          headers:
            Location:
              schema:
                type: string
              description: /v1/keys/{id}
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/CreatedKey'
        '400':
          description: Malformed body (not JSON, not multipart)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: The body, an image or a point cloud exceeds its limit
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
      security:
      - bearer: []
  /v1/keys/{id}:
    delete:
      tags:
      - keys
      summary: |-
        Revokes a key at once on every replica (each request reads the key's row). The last active
        admin key cannot be revoked (409 `last_admin_key`): create another one first.
      operationId: revokeKey
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
      responses:
        '204':
          description: ''
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '409':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
      security:
      - bearer: []
  /v1/maps:
    get:
      tags:
      - maps
      operationId: listMaps
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapList'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
    post:
      tags:
      - maps
      summary: |-
        Starts importing a semantic raster as a map: the answer (202) is the queued job, polled at
        its `Location`. The map appears, with all its submaps, in one transaction when the job
        succeeds, exactly as after `l2rsi map import`; until then an existing map of the name stays
        as it was. One job per map name at a time (409 `import_running`); a job does not survive its
        server (a restart ends it as `import_interrupted`).
      operationId: importMap
      requestBody:
        content:
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/ImportForm'
            example:
              import:
                name: munich
                replace: false
              raster: (a uint8 GeoTIFF in UTM)
            encoding:
              import:
                contentType: application/json
        required: true
      responses:
        '202':
          description: The job, queued
          headers:
            Location:
              schema:
                type: string
              description: /v1/jobs/{id}
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ImportJob'
        '400':
          description: Malformed body (not JSON, not multipart)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '409':
          description: The map exists (no `replace`), or an import of it is running
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: The body, an image or a point cloud exceeds its limit
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: Unsupported content type
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: A parameter or the body is well-formed but invalid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
      security:
      - bearer: []
  /v1/maps/{map}:
    get:
      tags:
      - maps
      operationId: getMap
      parameters:
      - name: map
        in: path
        description: map name
        required: true
        schema:
          type: string
      - name: If-None-Match
        in: header
        description: an ETag of an earlier answer
        required: false
        schema:
          type:
          - string
          - 'null'
      responses:
        '200':
          description: ''
          headers:
            ETag:
              schema:
                type: string
              description: changes when the map is imported again
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapInfo'
        '304':
          description: not modified since the ETag in If-None-Match
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
    delete:
      tags:
      - maps
      summary: 'Deletes a map with its submaps and tiles (admin). Its sessions end: their next query is a 404.'
      operationId: deleteMap
      parameters:
      - name: map
        in: path
        description: map name
        required: true
        schema:
          type: string
      responses:
        '204':
          description: ''
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/maps/{map}/localize:
    post:
      tags:
      - localize
      summary: 'Localise one BEV: JSON (`image_png_base64` + heading) or multipart (`image` PNG part + `query` JSON part).'
      operationId: localize
      parameters:
      - name: map
        in: path
        description: map name
        required: true
        schema:
          type: string
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/LocalizeJson'
            example:
              compass_deg: 90.0
              image_png_base64: iVBORw0KGgo…
              top_n: 5
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/LocalizeForm'
            example:
              image: (a heading-up 8-bit class-index PNG)
              query:
                top_n: 5
                yaw: 0.7
            encoding:
              query:
                contentType: application/json
        required: true
      responses:
        '200':
          description: the top-N submaps, best first
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/LocalizeResult'
            application/geo+json:
              schema:
                $ref: '#/components/schemas/LocalizeFeatureCollection'
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: No such map, session, key or tile
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '409':
          description: the map was embedded with another model
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: The body, an image or a point cloud exceeds its limit
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: Unsupported content type
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: A parameter or the body is well-formed but invalid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/maps/{map}/sessions:
    get:
      tags:
      - sessions
      summary: Live sessions of a map, most recently updated first (for dashboards).
      operationId: listMapSessions
      parameters:
      - name: map
        in: path
        required: true
        schema:
          type: string
      - name: limit
        in: query
        description: Most sessions to list (default 50, at most 1000).
        required: false
        schema:
          type: integer
          format: int32
          minimum: 0
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SessionList'
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: A parameter or the body is well-formed but invalid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/maps/{map}/submaps:
    get:
      tags:
      - maps
      summary: Submap centres within a box, for the map page's overlay.
      operationId: listSubmaps
      parameters:
      - name: map
        in: path
        required: true
        schema:
          type: string
      - name: bbox
        in: query
        description: '`min_e,min_n,max_e,max_n` in the map CRS (required).'
        required: true
        schema:
          type: string
      - name: limit
        in: query
        description: Most centres to return (default 5000, at most 50000).
        required: false
        schema:
          type: integer
          minimum: 0
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SubmapList'
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/maps/{map}/tiles:
    get:
      tags:
      - maps
      summary: How the map's semantic raster is tiled, and the class colours.
      operationId: getTileMeta
      parameters:
      - name: map
        in: path
        required: true
        schema:
          type: string
      responses:
        '200':
          description: ''
          headers:
            ETag:
              schema:
                type: string
              description: changes when the map is imported again
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TileMeta'
        '304':
          description: not modified since the ETag in If-None-Match
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/maps/{map}/tiles/{z}/{x}/{y}:
    get:
      tags:
      - maps
      summary: |-
        One 256 px palette PNG tile of the map's semantic raster (unknown is transparent); `y` may
        carry a `.png` suffix.
      operationId: getTile
      parameters:
      - name: map
        in: path
        required: true
        schema:
          type: string
      - name: z
        in: path
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: x
        in: path
        required: true
        schema:
          type: integer
          format: int32
          minimum: 0
      - name: y
        in: path
        required: true
        schema:
          type: string
      responses:
        '200':
          description: ''
          headers:
            ETag:
              schema:
                type: string
              description: changes when the map is imported again
          content:
            image/png:
              schema:
                type: string
                format: binary
        '304':
          description: not modified since the ETag in If-None-Match
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/sessions:
    post:
      tags:
      - sessions
      operationId: createSession
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CreateSession'
            example:
              map: munich
              params:
                k: 30
              refiner: stpe
        required: true
      responses:
        '201':
          description: ''
          headers:
            Location:
              schema:
                type: string
              description: /v1/sessions/{id}
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SessionInfo'
        '400':
          description: Malformed body (not JSON, not multipart)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: The body, an image or a point cloud exceeds its limit
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/sessions/{id}:
    get:
      tags:
      - sessions
      operationId: getSession
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
      - name: track
        in: query
        description: Include the dead-reckoned track.
        required: false
        schema:
          type: boolean
      responses:
        '200':
          description: 'the session; as GeoJSON (`Accept: application/geo+json`) its last estimate and, with `track=true`, its track placed at that estimate'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SessionInfo'
            application/geo+json:
              schema:
                $ref: '#/components/schemas/SessionFeatureCollection'
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: A parameter or the body is well-formed but invalid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
    delete:
      tags:
      - sessions
      operationId: deleteSession
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
      responses:
        '204':
          description: ''
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/sessions/{id}/density:
    get:
      tags:
      - sessions
      summary: The current STPE density on a grid, for dashboards.
      operationId: getSessionDensity
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
      - name: bbox
        in: query
        description: '`min_e,min_n,max_e,max_n` in the map CRS; default: 600 m around the estimate.'
        required: false
        schema:
          type: string
      - name: cell_m
        in: query
        description: Grid cell in metres (default 10).
        required: false
        schema:
          type: number
          format: double
      - name: format
        in: query
        description: '`json` (default) or `png` (grayscale, brightest = densest).'
        required: false
        schema:
          type: string
      responses:
        '200':
          description: 'the density grid (JSON), or a grayscale PNG (`format=png` or `Accept: image/png`)'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DensityGrid'
            image/png:
              schema:
                type: string
                format: binary
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/sessions/{id}/queries:
    post:
      tags:
      - sessions
      summary: |-
        Post queries: JSON `{"queries": [...]}` with base64 BEVs, or multipart with a `queries` JSON
        part whose items name their BEV part in `bev_part`, or their point cloud in `cloud_part`
        (+ `labels_part` for KITTI). A re-sent sequence number returns its
        stored answer; a gap or a number never applied → 409 naming the expected number.
      operationId: postQueries
      parameters:
      - name: id
        in: path
        required: true
        schema:
          type: string
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/QueryBatch'
            example:
              queries:
              - bev_png_base64: iVBORw0KGgo…
                odom:
                  x: 0.0
                  y: 0.0
                  yaw: 0.1
                seq: 0
                yaw: 0.7
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/QueryBatchForm'
            example:
              c1: (000001.bin)
              l1: (000001.label)
              queries:
                queries:
                - cloud_part: c1
                  format: kitti
                  labels_part: l1
                  odom:
                    x: 5.0
                    y: 0.1
                    yaw: 0.1
                  seq: 1
                  yaw: 0.72
            encoding:
              queries:
                contentType: application/json
        required: true
      responses:
        '200':
          description: one answer per query, in order
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/QueryBatchResult'
            application/geo+json:
              schema:
                $ref: '#/components/schemas/EstimateFeatureCollection'
        '400':
          description: Malformed path parameter
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '404':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '409':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/version:
    get:
      tags:
      - service
      operationId: getVersion
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/VersionInfo'
        '401':
          description: No API key, or an unknown or revoked one
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '403':
          description: The key lacks the scope this route needs
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The key's request rate is exceeded
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '500':
          description: Internal error (details in the server log under the request's x-request-id)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: The database is unavailable, the service is at capacity, or the request timed out
          headers:
            Retry-After:
              schema:
                type: integer
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
components:
  schemas:
    BevForm:
      type: object
      description: 'Multipart form of `POST /v1/bev`: a point-cloud submap and its heading.'
      required:
      - cloud
      properties:
        cloud:
          type: string
          format: binary
          description: 'Point-cloud submap in base_link: PCD, PLY or KITTI `.bin`.'
        labels:
          type:
          - string
          - 'null'
          format: binary
          description: KITTI `.label` file of `cloud`.
        query:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/CloudParams'
            description: The heading and cloud options (JSON).
    BoundsProjected:
      type: object
      required:
      - min_e
      - min_n
      - max_e
      - max_n
      - epsg
      properties:
        epsg:
          type: integer
          format: int32
          minimum: 0
        max_e:
          type: number
          format: double
        max_n:
          type: number
          format: double
        min_e:
          type: number
          format: double
        min_n:
          type: number
          format: double
    BoundsWgs84:
      type: object
      required:
      - west
      - south
      - east
      - north
      properties:
        east:
          type: number
          format: double
        north:
          type: number
          format: double
        south:
          type: number
          format: double
        west:
          type: number
          format: double
    ClassColour:
      type: object
      required:
      - index
      - name
      - color
      properties:
        color:
          type: string
          description: '`#rrggbb`.'
        index:
          type: integer
          format: int32
          minimum: 0
        name:
          type: string
    CloudParams:
      type: object
      description: Point-cloud options of a multipart localisation or BEV request (`query` part).
      properties:
        compass_deg:
          type:
          - number
          - 'null'
          format: double
        format:
          type:
          - string
          - 'null'
          description: '`pcd`, `kitti` or `ply` (default: from the `cloud` part''s file name).'
        label_field:
          type:
          - string
          - 'null'
          description: Per-point label field of PCD/PLY (default from the configuration).
        label_map:
          type:
          - object
          - 'null'
          description: Raw label id → class (1 road, 2 sidewalk, 3 vegetation, 4 building); default SemanticKITTI.
        search:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/SearchKind'
        top_n:
          type:
          - integer
          - 'null'
          minimum: 0
        yaw:
          type:
          - number
          - 'null'
          format: double
      additionalProperties: false
    CreateKey:
      type: object
      description: Body of `POST /v1/keys`.
      required:
      - name
      - scopes
      properties:
        name:
          type: string
          description: Who or what uses the key, e.g. `fleet-backend-eu`.
        scopes:
          type: array
          items:
            $ref: '#/components/schemas/Scope'
      additionalProperties: false
    CreateSession:
      type: object
      description: Body of `POST /v1/sessions`.
      required:
      - map
      properties:
        map:
          type: string
          description: Map to localise on.
        params:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/RefineParams'
            description: Refinement parameters (SPEC §5); missing ones take their defaults, unknown ones are refused.
        refiner:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/Refiner'
            description: |-
              `stpe-recover` (default: the benchmark's best), `stpe` (the paper's method, SPEC §5), `pf`
              or `none`.
      additionalProperties: false
    CreatedKey:
      type: object
      description: 'A new key: the secret appears here once and is stored only as its SHA-256.'
      required:
      - key
      - secret
      properties:
        key:
          $ref: '#/components/schemas/KeyInfo'
        secret:
          type: string
          description: 'Send as `Authorization: Bearer <secret>`.'
    DensityGrid:
      type: object
      required:
      - epsg
      - min_e
      - max_n
      - cell_m
      - width
      - height
      - values
      - max
      properties:
        cell_m:
          type: number
          format: double
        epsg:
          type: integer
          format: int32
          minimum: 0
        height:
          type: integer
          minimum: 0
        max:
          type: number
          format: float
        max_n:
          type: number
          format: double
        min_e:
          type: number
          format: double
          description: West edge of column 0 and north edge of row 0 (map CRS, m).
        values:
          type: array
          items:
            type: number
            format: float
          description: 'Row-major, row 0 = north; STPE: `P_t` at cell centres; PF: particles per cell.'
        width:
          type: integer
          minimum: 0
    ErrorBody:
      type: object
      required:
      - error
      properties:
        error:
          $ref: '#/components/schemas/ErrorDetail'
    ErrorDetail:
      type: object
      required:
      - code
      - message
      properties:
        code:
          type: string
          description: Stable machine-readable code, e.g. `map_not_found`.
        message:
          type: string
          description: What went wrong, for a person.
    EstimateFeature:
      type: object
      description: One estimate of a session answer.
      required:
      - type
      - geometry
      - properties
      properties:
        geometry:
          $ref: '#/components/schemas/PointGeometry'
        properties:
          $ref: '#/components/schemas/EstimateProperties'
        type:
          type: string
          description: Always `Feature`.
          example: Feature
    EstimateFeatureCollection:
      type: object
      description: |-
        A session batch's answers as a FeatureCollection: one Point per answer that has an estimate,
        in sequence order.
      required:
      - type
      - features
      properties:
        features:
          type: array
          items:
            $ref: '#/components/schemas/EstimateFeature'
        type:
          type: string
          description: Always `FeatureCollection`.
          example: FeatureCollection
    EstimateOut:
      type: object
      required:
      - easting
      - northing
      - lon
      - lat
      - cov
      - sigma_major_m
      properties:
        cov:
          type: array
          items:
            type: array
            items:
              type: number
              format: double
          description: 2×2 covariance (m²) in the map CRS.
        easting:
          type: number
          format: double
        lat:
          type: number
          format: double
        lon:
          type: number
          format: double
        northing:
          type: number
          format: double
        sigma_major_m:
          type: number
          format: double
          description: '√ of the covariance''s largest eigenvalue (m): the spread along the worst axis.'
    EstimateProperties:
      type: object
      description: Properties of a session answer's estimate feature.
      required:
      - seq
      - trusted
      - easting
      - northing
      - sigma_major_m
      - replayed
      properties:
        easting:
          type: number
          format: double
        error_m:
          type:
          - number
          - 'null'
          format: double
        northing:
          type: number
          format: double
        replayed:
          type: boolean
        seq:
          type: integer
          format: int64
          minimum: 0
        sigma_major_m:
          type: number
          format: double
          description: √ of the covariance's largest eigenvalue (m).
        timestamp:
          type:
          - number
          - 'null'
          format: double
        trusted:
          type: boolean
    Health:
      type: object
      required:
      - status
      properties:
        status:
          type: string
    ImportForm:
      type: object
      description: Multipart form of `POST /v1/maps`.
      required:
      - import
      - raster
      properties:
        import:
          $ref: '#/components/schemas/ImportRequest'
          description: What to import the raster as (JSON).
        raster:
          type: string
          format: binary
          description: |-
            The semantic raster: a single-band uint8 GeoTIFF in a UTM CRS, or an 8-bit grayscale or
            palette PNG of class indices (then with `world_file` and `epsg`). Told by its first bytes.
        world_file:
          type:
          - string
          - 'null'
          description: The PNG's ESRI world file (six lines of text).
      additionalProperties: false
    ImportJob:
      type: object
      description: An import job as the API shows it.
      required:
      - id
      - map
      - state
      - phase
      - done
      - source
      - created_at_ms
      - updated_at_ms
      properties:
        created_at_ms:
          type: integer
          format: int64
        done:
          type: integer
          format: int64
          description: Submaps embedded so far.
          minimum: 0
        error:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/JobError'
            description: Why a failed job failed.
        finished_at_ms:
          type:
          - integer
          - 'null'
          format: int64
        id:
          type: string
          description: The job's id; also the `import_id` of the map it writes.
        map:
          type: string
          description: The map being imported.
        phase:
          type: string
          description: '`waiting` (queued), `reading`, `embedding`, `writing`, then `done` or `failed`.'
        source:
          type: string
          description: The uploaded file's name.
        state:
          $ref: '#/components/schemas/JobState'
        total:
          type:
          - integer
          - 'null'
          format: int64
          description: Submaps to embed (known once the raster is read).
          minimum: 0
        updated_at_ms:
          type: integer
          format: int64
          description: Last heartbeat or change.
      example:
        created_at_ms: 1765843200000
        done: 2048
        error: null
        finished_at_ms: null
        id: 5f0c3a9e1b2d4c6f
        map: munich
        phase: embedding
        source: munich.tif
        state: running
        total: 9120
        updated_at_ms: 1765843212000
    ImportRequest:
      type: object
      description: 'The JSON part `import` of `POST /v1/maps`: what to import the uploaded raster as.'
      required:
      - name
      properties:
        crop_utm:
          type:
          - array
          - 'null'
          items:
            type: number
            format: double
          description: 'Import only this box of the raster, in its CRS: `[min_e, min_n, max_e, max_n]`.'
        epsg:
          type:
          - integer
          - 'null'
          format: int32
          description: UTM CRS of a PNG raster (e.g. 32632 for zone 32N); a GeoTIFF carries its own.
          minimum: 0
        name:
          type: string
          description: The map's name (1–128 bytes).
        replace:
          type: boolean
          description: Replace a map of the same name (in the transaction that writes the new one).
      additionalProperties: false
      example:
        epsg: 32632
        name: munich
        replace: false
    JobError:
      type: object
      description: The error a failed job ended with (the codes of the API's errors).
      required:
      - code
      - message
      properties:
        code:
          type: string
        message:
          type: string
    JobList:
      type: object
      required:
      - jobs
      properties:
        jobs:
          type: array
          items:
            $ref: '#/components/schemas/ImportJob'
    JobState:
      type: string
      description: 'Where an import job is. `Queued` and `Running` are active: at most one active job per map name.'
      enum:
      - queued
      - running
      - succeeded
      - failed
    KeyInfo:
      type: object
      description: 'A key as listed: never its secret.'
      required:
      - id
      - name
      - scopes
      - created_at_ms
      properties:
        created_at_ms:
          type: integer
          format: int64
        id:
          type: string
        name:
          type: string
        revoked_at_ms:
          type:
          - integer
          - 'null'
          format: int64
        scopes:
          type: array
          items:
            $ref: '#/components/schemas/Scope'
    KeyList:
      type: object
      required:
      - keys
      properties:
        keys:
          type: array
          items:
            $ref: '#/components/schemas/KeyInfo'
    LineStringGeometry:
      type: object
      description: A GeoJSON LineString (`[[lon, lat], …]`).
      required:
      - type
      - coordinates
      properties:
        coordinates:
          type: array
          items:
            type: array
            items:
              type: number
              format: double
          description: '`[lon, lat]` pairs, WGS84 degrees.'
        type:
          type: string
          description: Always `LineString`.
          example: LineString
    LocalizeFeatureCollection:
      type: object
      description: The top-N submaps of a localisation as a FeatureCollection, best first.
      required:
      - type
      - features
      - properties
      properties:
        features:
          type: array
          items:
            $ref: '#/components/schemas/SubmapFeature'
        properties:
          $ref: '#/components/schemas/LocalizeSummary'
        type:
          type: string
          description: Always `FeatureCollection`.
          example: FeatureCollection
    LocalizeForm:
      type: object
      description: |-
        Multipart form of `POST /v1/maps/{map}/localize`: a `query` JSON part and either an `image`
        (heading-up class-index BEV PNG) or a `cloud` point-cloud submap (+ `labels` for KITTI).
      required:
      - query
      properties:
        cloud:
          type:
          - string
          - 'null'
          format: binary
          description: 'Point-cloud submap in base_link: PCD, PLY or KITTI `.bin`.'
        image:
          type:
          - string
          - 'null'
          format: binary
          description: Heading-up BEV, 8-bit class-index PNG (row 0 = ahead, column 0 = the vehicle's left).
        labels:
          type:
          - string
          - 'null'
          format: binary
          description: KITTI `.label` file of `cloud`.
        query:
          $ref: '#/components/schemas/CloudParams'
          description: The heading and options (JSON). `format`, `label_field`, `label_map` apply to a cloud only.
    LocalizeJson:
      type: object
      description: 'JSON form of a localisation: the BEV as a base64 class-index PNG plus the parameters.'
      required:
      - image_png_base64
      properties:
        compass_deg:
          type:
          - number
          - 'null'
          format: double
        image_png_base64:
          type: string
          description: Heading-up BEV (row 0 = ahead, column 0 = the vehicle's left), 8-bit class-index PNG, base64.
        search:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/SearchKind'
        top_n:
          type:
          - integer
          - 'null'
          minimum: 0
        yaw:
          type:
          - number
          - 'null'
          format: double
      additionalProperties: false
    LocalizeParams:
      type: object
      description: Query parameters of a localisation, in the JSON body or the multipart `query` part.
      properties:
        compass_deg:
          type:
          - number
          - 'null'
          format: double
          description: Compass heading in degrees (0 = north, clockwise). Exactly one of `yaw`, `compass_deg`.
        search:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/SearchKind'
            description: '`hnsw` (default) or `exact`.'
        top_n:
          type:
          - integer
          - 'null'
          description: Number of results (default from the configuration).
          minimum: 0
        yaw:
          type:
          - number
          - 'null'
          format: double
          description: ENU yaw of the vehicle in radians (0 = east, counter-clockwise). Exactly one of `yaw`, `compass_deg`.
      additionalProperties: false
    LocalizeResult:
      type: object
      required:
      - map
      - model
      - candidates
      - timings
      properties:
        candidates:
          type: array
          items:
            $ref: '#/components/schemas/RankedSubmap'
        map:
          type: string
        model:
          type: string
        timings:
          $ref: '#/components/schemas/StageTimings'
    LocalizeSummary:
      type: object
      description: What a localisation's FeatureCollection says besides its features.
      required:
      - map
      - model
      - timings
      properties:
        map:
          type: string
        model:
          type: string
        timings:
          $ref: '#/components/schemas/StageTimings'
    MapInfo:
      type: object
      required:
      - name
      - epsg
      - submap_count
      - bounds
      - model_name
      - model_sha256
      - descriptor_dim
      - input_px
      - submap_m
      - stride_m
      - road_core_m
      - raster
      - created_at_ms
      properties:
        bounds:
          $ref: '#/components/schemas/BoundsProjected'
        bounds_wgs84:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/BoundsWgs84'
        created_at_ms:
          type: integer
          format: int64
        descriptor_dim:
          type: integer
          minimum: 0
        epsg:
          type: integer
          format: int32
          minimum: 0
        input_px:
          type: integer
          minimum: 0
        model_name:
          type: string
        model_sha256:
          type: string
        name:
          type: string
        raster:
          $ref: '#/components/schemas/RasterMeta'
        road_core_m:
          type: number
          format: double
        stride_m:
          type: number
          format: double
        submap_count:
          type: integer
          minimum: 0
        submap_m:
          type: number
          format: double
    MapList:
      type: object
      required:
      - maps
      properties:
        maps:
          type: array
          items:
            $ref: '#/components/schemas/MapInfo'
    ModelSummary:
      type: object
      required:
      - name
      - sha256
      - input_px
      - submap_m
      - descriptor_dim
      properties:
        descriptor_dim:
          type: integer
          minimum: 0
        input_px:
          type: integer
          minimum: 0
        name:
          type: string
        sha256:
          type: string
        submap_m:
          type: number
          format: double
    OdomIn:
      type: object
      description: 'Odometry pose of `base_link` in the vehicle''s `odom` frame (REP-105): metres, radians.'
      required:
      - x
      - y
      - yaw
      properties:
        x:
          type: number
          format: double
        y:
          type: number
          format: double
        yaw:
          type: number
          format: double
      additionalProperties: false
    PointGeometry:
      type: object
      description: A GeoJSON Point (`[lon, lat]`).
      required:
      - type
      - coordinates
      properties:
        coordinates:
          type: array
          items:
            type: number
            format: double
          description: '`[lon, lat]`, WGS84 degrees.'
        type:
          type: string
          description: Always `Point`.
          example: Point
    QueryBatch:
      type: object
      required:
      - queries
      properties:
        queries:
          type: array
          items:
            $ref: '#/components/schemas/QueryItem'
          description: Queries in driving order.
      additionalProperties: false
    QueryBatchForm:
      type: object
      description: |-
        Multipart form of `POST /v1/sessions/{id}/queries`: the `queries` JSON part, whose items name
        their BEV PNG (`bev_part`) or point cloud (`cloud_part`, `labels_part`); every other part is
        one of those named files.
      required:
      - queries
      properties:
        queries:
          $ref: '#/components/schemas/QueryBatch'
      additionalProperties:
        type: string
        format: binary
    QueryBatchResult:
      type: object
      required:
      - session
      - results
      properties:
        results:
          type: array
          items:
            $ref: '#/components/schemas/QueryResult'
        session:
          type: string
    QueryItem:
      type: object
      description: One query of a batch.
      required:
      - seq
      - odom
      properties:
        bev_part:
          type:
          - string
          - 'null'
          description: Name of the multipart part holding the BEV PNG (multipart body).
        bev_png_base64:
          type:
          - string
          - 'null'
          description: Heading-up BEV as a base64 class-index PNG (JSON body).
        cloud_part:
          type:
          - string
          - 'null'
          description: |-
            Instead of a BEV: the multipart part holding a point-cloud submap in base_link
            (PCD, PLY or KITTI `.bin`), made into a north-up BEV with the heading (SPEC §3).
        compass_deg:
          type:
          - number
          - 'null'
          format: double
          description: Magnetometer heading in compass degrees (0 = north, clockwise; |compass_deg| ≤ 720).
        format:
          type:
          - string
          - 'null'
          description: '`pcd`, `kitti` or `ply` (default: from the cloud part''s file name).'
        label_field:
          type:
          - string
          - 'null'
          description: Per-point label field of PCD/PLY (default from the configuration).
        labels_part:
          type:
          - string
          - 'null'
          description: The part holding the KITTI `.label` file of `cloud_part`.
        odom:
          $ref: '#/components/schemas/OdomIn'
          description: Odometry pose of the submap's reference scan in the vehicle's odom frame.
        seq:
          type: integer
          format: int64
          description: 'Sequence number (0..=2^53): consecutive within the session (the first query''s number is free).'
          minimum: 0
        timestamp:
          type:
          - number
          - 'null'
          format: double
          description: Seconds (any epoch), echoed back.
        truth:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/TruthIn'
            description: 'Ground truth (map CRS), for field tests and demos: stored and shown, never used to localise.'
        yaw:
          type:
          - number
          - 'null'
          format: double
          description: Magnetometer heading as ENU yaw (radians, |yaw| ≤ 4π). Exactly one of `yaw`, `compass_deg`.
      additionalProperties: false
    QueryResult:
      type: object
      description: The answer to one query of a batch.
      required:
      - seq
      - raw
      - refined
      - trusted
      - track
      - theta_align
      - window_queries
      - used_queries
      - particles
      - timings
      properties:
        error_m:
          type:
          - number
          - 'null'
          format: double
          description: Distance from the estimate to the truth (m), when both exist.
        estimate:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/EstimateOut'
        margin:
          type:
          - number
          - 'null'
          format: double
          description: Top score over the best rival's more than 2r away.
        particles:
          type: integer
          minimum: 0
        raw:
          type: array
          items:
            $ref: '#/components/schemas/RankedSubmap'
          description: Top-N by descriptor similarity.
        refined:
          type: array
          items:
            $ref: '#/components/schemas/RefinedSubmap'
          description: Top-N after refinement.
        replayed:
          type: boolean
          description: True when this answer is the stored one of a re-sent sequence number.
        seq:
          type: integer
          format: int64
          minimum: 0
        theta_align:
          type: number
          format: double
        timestamp:
          type:
          - number
          - 'null'
          format: double
        timings:
          $ref: '#/components/schemas/StageTimings'
        track:
          type: array
          items:
            type: number
            format: double
          description: Dead-reckoned track position (m, ENU, origin at the first query).
        trusted:
          type: boolean
          description: False while the estimate cannot be trusted yet (too few queries in the window, or no clear winner).
        truth:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/TruthIn'
            description: The ground truth sent with the query, if any.
        used_queries:
          type: integer
          minimum: 0
        window_queries:
          type: integer
          minimum: 0
    RankedSubmap:
      type: object
      description: One ranked submap with its centre in the map CRS and in WGS84.
      required:
      - rank
      - submap
      - similarity
      - easting
      - northing
      - epsg
      - lon
      - lat
      properties:
        easting:
          type: number
          format: double
        epsg:
          type: integer
          format: int32
          minimum: 0
        lat:
          type: number
          format: double
        lon:
          type: number
          format: double
        northing:
          type: number
          format: double
        rank:
          type: integer
          minimum: 0
        similarity:
          type: number
          format: float
        submap:
          type: integer
          format: int32
          minimum: 0
    RasterMeta:
      type: object
      description: Facts about the raster a map was imported from.
      required:
      - source
      - source_sha256
      - width
      - height
      - pixel_m
      properties:
        height:
          type: integer
          format: int64
          description: Raster height in pixels.
          minimum: 0
        pixel_m:
          type: number
          format: double
          description: Ground size of one pixel in metres.
        source:
          type: string
          description: File name of the raster (no folder).
        source_sha256:
          type: string
          description: SHA-256 of the raster file, lowercase hex.
        width:
          type: integer
          format: int64
          description: Raster width in pixels.
          minimum: 0
    Readiness:
      type: object
      required:
      - status
      - database
      - model
      - maps_loaded
      properties:
        database:
          type: string
        maps_loaded:
          type: integer
          minimum: 0
        model:
          $ref: '#/components/schemas/ModelSummary'
        status:
          type: string
    RefineParams:
      type: object
      description: |-
        Refinement parameters, settable per session. Missing fields take the SPEC defaults; unknown
        fields are refused (a misspelt parameter should not silently fall back to its default).
      properties:
        align_segment_m:
          type: number
          format: double
          description: Alignment segment length (m) for `θ_align`.
          default: 20.0
        eps_m:
          type: number
          format: double
          description: DBSCAN eps (m); the paper uses r for both.
          default: 30.0
        k:
          type: integer
          description: 'STPE K: candidates clustered per query.'
          default: 30
          minimum: 0
        lambda:
          type: number
          format: double
          description: 'λ: fraction of the window used.'
          default: 0.3
        pf_k:
          type: integer
          description: 'PF K: particles at a (re)start and candidates used per query.'
          default: 120
          minimum: 0
        pf_noise_m:
          type: number
          format: double
          description: 'PF motion noise: standard deviation (m) per axis per query (provisional).'
          default: 1.0
        pf_r_m:
          type: number
          format: double
          description: 'PF R (m): survival and counting radius.'
          default: 30.0
        r_m:
          type: number
          format: double
          description: 'r (m): half-side of the scoring square (eq. 10).'
          default: 30.0
        reach_sigmas:
          type: number
          format: double
          description: A component reaches submaps within `r + reach_sigmas·σ` of its mean on each axis.
          default: 5.0
        recover_disagree_m:
          type: number
          format: double
          description: '`stpe-recover`: travel (m) with the top submap unsupported after which a cut is tried.'
          default: 25.0
        recover_entry_queries:
          type: integer
          description: |-
            `stpe-recover`: when the track puts some window queries off the map and fewer than this
            many on it, were the vehicle at the current query's first candidate, it has just driven
            onto the map (with `recover_entry_support`), and an untrusted step answers with the
            current query's own ranking (0: never). The default, the window's length, leaves the
            decision to the support check.
          default: 50
          minimum: 0
        recover_entry_support:
          type: number
          format: double
          description: |-
            `stpe-recover`: the entry rule also needs this share of the window queries it puts on the
            map (when 3 or more) to have a component of their own mixture within `2r` of their place
            under the first candidate (0: no check).
          default: 0.3
        recover_fix_rival:
          type: boolean
          description: |-
            `stpe-recover`, on maps with room for a window (see `recover_lambda`): within
            `recover_hold_m` of its last trusted answer, an answer farther than
            `recover_hold_radius_m` from that answer moved on by the track is not trusted (the fix is
            its rival) and is held like an untrusted one. Off: `false`.
          default: true
        recover_hold_confirmed_m:
          type: number
          format: double
          description: |-
            `stpe-recover`, on maps with room for a window: once its trusted answers have agreed
            (each within `recover_hold_radius_m` of the one before, moved on by the track) over this
            many metres of travel, the hold's fix also outweighs a steady answer and holds wherever
            the map has a submap at its place; until they have agreed over half of it, the cut may
            second-guess a trusted answer and the fix gives way to an answer at the current query's
            own best match (0: none of these).
          default: 200.0
        recover_hold_m:
          type: number
          format: double
          description: |-
            `stpe-recover`: for this many metres of travel after its last trusted answer, an
            untrusted answer farther than `recover_hold_radius_m` from that answer moved on by the
            track (dead reckoning) gives way to the submap there, unless it is steady (the trust
            rule's stability check) or the entry rule's (0: never).
          default: 400.0
        recover_hold_radius_m:
          type: number
          format: double
          description: |-
            `stpe-recover`: how far (m) an untrusted answer may lie from the dead-reckoned last
            trusted answer before that is answered instead.
          default: 60.0
        recover_k:
          type: integer
          description: |-
            `stpe-recover`: its STPE window's K, the candidates clustered per query (in place of
            `k`, which stays the paper's 30 for `stpe`). 7 by the benchmark over every row
            (`reports/accuracy/robust/`): with this encoder a query's first few candidates hold most
            of its evidence, and the clusters of candidates 8–30 are mostly look-alikes whose mass
            the window accumulates.
          default: 7
          minimum: 0
        recover_keep_m:
          type: number
          format: double
          description: '`stpe-recover`: metres of the latest queries a cut window keeps.'
          default: 60.0
        recover_lambda:
          type: number
          format: double
          description: |-
            `stpe-recover`: λ of its window, the fraction of the window's queries whose mixtures it
            sums, on maps with room for a whole window (at least `(2·window_m / grid)²` submaps, the
            square a window's 250 m reach spans: 625 on the 20 m grid); smaller maps use `lambda`.
            1 (all of them) by the benchmark over every row (`reports/accuracy/robust/`): with
            `recover_k` components per query it can afford them, and the more queries vote, the
            sooner a look-alike is outvoted. The trust rule still counts the used queries as
            `lambda` would (`⌈lambda·n⌉` of a window of `n`), so a trusted answer needs as long a
            window as with `lambda`.
          default: 1.0
        recover_off_map_m:
          type: number
          format: double
          description: |-
            `stpe-recover`: for this many metres of travel after its last trusted answer (the hold's
            fix, so not with the hold off), no answer is trusted while that answer moved on by the
            track has no submap within `r` (the vehicle is off the map by dead reckoning). 2 km by
            the tiny and small maps (`reports/accuracy/robust/`): the hold's 400 m left most of their
            wrong trusted answers, given off the map.
          default: 2000.0
        recover_rank_weights:
          type: boolean
          description: |-
            `stpe-recover`, on maps with room for a window (see `recover_lambda`): a cluster of a
            query's candidates weighs the sum of `1/rank` over its members (the query's first
            candidate 1, its second ½, …) instead of their count (eq. 5, which `stpe` and smaller maps
            keep), so a street of look-alike submaps that fills a query's ranks 2–7 no longer
            outweighs the place the query ranks first (`reports/accuracy/robust/`). Off: `false`.
          default: true
        recover_snap_m:
          type: number
          format: double
          description: |-
            `stpe-recover`: an untrusted answer moves to the current query's first candidate when
            that lies within this many metres of it and among STPE's first `top_n` (0: never).
          default: 30.0
        recover_support_k:
          type: integer
          description: |-
            `stpe-recover`: the top submap is supported when it lies within `2r` of one of the
            current query's first this many candidates.
          default: 10
          minimum: 0
        scope:
          oneOf:
          - $ref: '#/components/schemas/StpeScope'
            description: STPE scope.
          default: database
        sigma_min_m:
          type: number
          format: double
          description: |-
            σ_min (m): floor of each component's standard deviations. 20 m by ablation on the
            development drive (Schaan, 400 queries; `reports/ablation/`): R@1 5 m 10.0 %, 10 m 10.5 %,
            20 m 18.8 %, 25 m 18.8 %, 40 m 17.0 % with the baseline encoder.
          default: 20.0
        top_c:
          type: integer
          description: |-
            C: candidates per query asked of the index. With scope `database` only `max(C, K)`
            matters; with scope `candidates` R@1 rose slowly with C on the development drive
            (30: 23.3 %, 50: 24.0 %, 100: 25.8 %, 200: 27.8 %), so 100 balances it against search time.
          default: 100
          minimum: 0
        top_n:
          type: integer
          description: Entries in the returned ranking.
          default: 10
          minimum: 0
        trust_max_spread:
          type: number
          format: double
          description: |-
            Trust rule (STPE, not PF): the estimate's larger standard deviation at most this times
            `r/√3`, that of a uniform distribution over the top submap's square (the widest an STPE
            estimate can be, so 1 turns the check off).
          default: 0.96
        trust_min_ratio:
          type: number
          format: double
          description: 'Trust rule: minimum ratio of the top score to the best rival''s.'
          default: 1.5
        trust_min_similarity:
          type: number
          format: double
          description: |-
            Trust rule (every refiner): the current query's first candidate must have at least this
            cosine similarity (−1: no floor). Chosen for `l2rsi-cnn-v3` (its cosine scale; choose it
            again with `scripts/trust_sweep.py` for another encoder). Only the reported flag:
            `stpe-recover`'s own rules read the flag without it.
          default: 0.7
        trust_min_used:
          type: integer
          description: 'Trust rule: minimum STPE used queries / PF queries survived.'
          default: 8
          minimum: 0
        trust_mode_on_map:
          type: boolean
          description: |-
            Trust rule (STPE, not PF): the mode of `P_t` that an ascent from the estimate reaches
            must lie on the map (a submap centre within `r`). Off: `false`.
          default: true
        trust_stable_m:
          type: number
          format: double
          description: 'Trust rule: the distance (m) of that check.'
          default: 30.0
        trust_stable_queries:
          type: integer
          description: |-
            Trust rule (every refiner): the answer must have moved with the vehicle over the last
            this many queries (0: no check): the answer of query `t − k`, shifted by the track from
            there, lies within `trust_stable_m` of the answer of `t`. Only the reported flag.
          default: 8
          minimum: 0
        window_len:
          type: integer
          description: 'L: window length in queries.'
          default: 50
          minimum: 0
        window_m:
          type: number
          format: double
          description: Window length in travelled metres.
          default: 250.0
      additionalProperties: false
    RefinedSubmap:
      type: object
      description: A refined submap in an answer.
      required:
      - rank
      - submap
      - easting
      - northing
      - lon
      - lat
      - score
      properties:
        easting:
          type: number
          format: double
        lat:
          type: number
          format: double
        lon:
          type: number
          format: double
        northing:
          type: number
          format: double
        rank:
          type: integer
          minimum: 0
        score:
          type: number
          format: double
          description: 'STPE: mean density over the submap''s square (eq. 10); PF: particles within R; none: similarity.'
        share:
          type:
          - number
          - 'null'
          format: double
          description: Share of the probability over all scored submaps (STPE, PF).
        similarity:
          type:
          - number
          - 'null'
          format: float
          description: Descriptor similarity, when the submap is among this query's candidates.
        submap:
          type: integer
          format: int32
          minimum: 0
    Refiner:
      type: string
      description: Which refinement a session runs.
      enum:
      - none
      - stpe
      - pf
      - stpe-recover
    Scope:
      type: string
      description: 'What a key may do. Scopes are independent: `admin` does not imply `read`.'
      enum:
      - admin
      - query
      - read
    SearchKind:
      type: string
      description: '`hnsw` (approximate, fast) or `exact` (brute force).'
      enum:
      - hnsw
      - exact
    SessionFeature:
      oneOf:
      - $ref: '#/components/schemas/EstimateFeature'
      - $ref: '#/components/schemas/TrackFeature'
      description: 'A feature of a session: its last estimate or its track.'
    SessionFeatureCollection:
      type: object
      description: |-
        A session as a FeatureCollection: the last answer's estimate (a Point) and, with
        `?track=true`, the dead-reckoned track placed at that estimate (a LineString).
      required:
      - type
      - features
      - properties
      properties:
        features:
          type: array
          items:
            $ref: '#/components/schemas/SessionFeature'
        properties:
          $ref: '#/components/schemas/SessionSummaryProperties'
        type:
          type: string
          description: Always `FeatureCollection`.
          example: FeatureCollection
    SessionInfo:
      type: object
      description: A session as the API shows it.
      required:
      - id
      - map
      - refiner
      - params
      - query_count
      - created_at_ms
      - updated_at_ms
      properties:
        created_at_ms:
          type: integer
          format: int64
        id:
          type: string
        last:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/QueryResult'
            description: Answer to the last query.
        last_seq:
          type:
          - integer
          - 'null'
          format: int64
          minimum: 0
        map:
          type: string
        params:
          $ref: '#/components/schemas/RefineParams'
          description: The effective parameters (defaults filled in).
        query_count:
          type: integer
          format: int64
          minimum: 0
        refiner:
          $ref: '#/components/schemas/Refiner'
        track:
          type:
          - array
          - 'null'
          items:
            type: array
            items:
              type: number
              format: double
          description: Dead-reckoned track `[seq, x, y]` (metres, ENU, origin at the first query); with `?track=true`.
        updated_at_ms:
          type: integer
          format: int64
    SessionList:
      type: object
      required:
      - sessions
      properties:
        sessions:
          type: array
          items:
            $ref: '#/components/schemas/SessionSummary'
    SessionSummary:
      type: object
      description: A session as the dashboard's list shows it.
      required:
      - id
      - map
      - refiner
      - query_count
      - created_at_ms
      - updated_at_ms
      - trusted
      properties:
        created_at_ms:
          type: integer
          format: int64
        error_m:
          type:
          - number
          - 'null'
          format: double
          description: Distance of the last estimate to the truth the vehicle sent, if it sent one.
        estimate:
          oneOf:
          - type: 'null'
          - $ref: '#/components/schemas/EstimateOut'
        id:
          type: string
        last_seq:
          type:
          - integer
          - 'null'
          format: int64
          minimum: 0
        map:
          type: string
        query_count:
          type: integer
          format: int64
          minimum: 0
        refiner:
          type: string
        trusted:
          type: boolean
        updated_at_ms:
          type: integer
          format: int64
    SessionSummaryProperties:
      type: object
      description: What a session's FeatureCollection says besides its features.
      required:
      - id
      - map
      - query_count
      properties:
        id:
          type: string
        last_seq:
          type:
          - integer
          - 'null'
          format: int64
          minimum: 0
        map:
          type: string
        query_count:
          type: integer
          format: int64
          minimum: 0
    StageTimings:
      type: object
      description: Per-stage wall time of one query in milliseconds.
      required:
      - bev_ms
      - embed_ms
      - search_ms
      - refine_ms
      properties:
        bev_ms:
          type: number
          format: double
          description: Point cloud or PNG to a north-up BEV.
        embed_ms:
          type: number
          format: double
          description: BEV to descriptor (the encoder).
        refine_ms:
          type: number
          format: double
          description: Spatio-temporal refinement (0 for a single query).
        search_ms:
          type: number
          format: double
          description: Descriptor search over the map.
    StpeScope:
      type: string
      description: Which submaps STPE scores.
      enum:
      - database
      - candidates
    SubmapFeature:
      type: object
      description: One ranked submap centre.
      required:
      - type
      - geometry
      - properties
      properties:
        geometry:
          $ref: '#/components/schemas/PointGeometry'
        properties:
          $ref: '#/components/schemas/RankedSubmap'
        type:
          type: string
          description: Always `Feature`.
          example: Feature
    SubmapList:
      type: object
      required:
      - submaps
      - truncated
      properties:
        submaps:
          type: array
          items:
            $ref: '#/components/schemas/SubmapPoint'
        truncated:
          type: boolean
          description: More submaps lie in the box than `limit`.
    SubmapPoint:
      type: object
      required:
      - submap
      - easting
      - northing
      properties:
        easting:
          type: number
          format: double
        northing:
          type: number
          format: double
        submap:
          type: integer
          format: int32
          minimum: 0
    TileMeta:
      type: object
      description: |-
        Geometry of a map's tiles: zoom `max_zoom` is native (`pixel_m` m/px), each zoom below halves it;
        tile `(z, x, y)` covers 256 px of zoom `z` from the raster's north-west corner `(min_e, max_n)`.
      required:
      - epsg
      - min_e
      - max_n
      - pixel_m
      - width
      - height
      - tile_px
      - max_zoom
      - tile_count
      - classes
      properties:
        classes:
          type: array
          items:
            $ref: '#/components/schemas/ClassColour'
          description: Colours of the classes in the tiles (class 0 is transparent).
        epsg:
          type: integer
          format: int32
          minimum: 0
        height:
          type: integer
          format: int64
          minimum: 0
        max_n:
          type: number
          format: double
        max_zoom:
          type: integer
          format: int32
          minimum: 0
        min_e:
          type: number
          format: double
        pixel_m:
          type: number
          format: double
        tile_count:
          type: integer
          format: int64
          minimum: 0
        tile_px:
          type: integer
          minimum: 0
        width:
          type: integer
          format: int64
          minimum: 0
    TrackFeature:
      type: object
      description: The dead-reckoned track placed at the last estimate.
      required:
      - type
      - geometry
      - properties
      properties:
        geometry:
          $ref: '#/components/schemas/LineStringGeometry'
        properties:
          $ref: '#/components/schemas/TrackProperties'
        type:
          type: string
          description: Always `Feature`.
          example: Feature
    TrackProperties:
      type: object
      description: Properties of a session's track feature.
      required:
      - first_seq
      - last_seq
      - placed_at
      properties:
        first_seq:
          type: integer
          format: int64
          description: Sequence numbers of the first and the last point.
          minimum: 0
        last_seq:
          type: integer
          format: int64
          minimum: 0
        placed_at:
          type: string
          description: 'What fixes the track''s position: its last point is the last estimate.'
          example: last_estimate
    TruthIn:
      type: object
      description: |-
        A ground-truth position a test vehicle may send (RTK-GNSS, a simulator): stored with the
        answer and shown on the dashboard with the error to the estimate; never used to localise.
      required:
      - easting
      - northing
      properties:
        easting:
          type: number
          format: double
          description: Map CRS, metres.
        northing:
          type: number
          format: double
      additionalProperties: false
    VersionInfo:
      type: object
      description: |-
        What runs: the service version, the encoder (name and SHA-256 of its file) and the database
        schema version.
      required:
      - service
      - model
      - schema_version
      properties:
        model:
          $ref: '#/components/schemas/ModelSummary'
        schema_version:
          type: integer
          format: int64
          description: The newest database migration applied by this build.
        service:
          type: string
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: An API key (`l2rsi key create`); scopes admin, query, read
security:
- bearer: []
tags:
- name: health
- name: service
  description: what runs (scope read)
- name: metrics
- name: maps
- name: localize
- name: sessions
- name: keys
  description: API keys (scope admin)
