# lifemap HTTP API: the machine-readable contract. Hand-written; it must agree with
# ../shared/API.md, with `lifemap::api::ROUTES` and with the wire types in `src/api/dto.rs`.
# The server serves this file verbatim at GET /openapi.yaml and draws it at GET /docs/.
#
# tests/openapi.rs checks it against the router and the source (every error `code` the server
# can return is named here), and every response of the integration tests' servers is validated
# against the schema given for its operation and status (tests/common/spec.rs).
openapi: 3.1.0
info:
  title: lifemap
  version: 0.1.0
  summary: A shared, persistent visual map service for robot fleets.
  description: |
    Robots upload keyframes (pose, camera, ORB keypoints and descriptors, optional landmarks or
    depth) into sessions of a map; the server stores them for place recognition,
    relocalization, lifelong bounds and session merging.

    ## Conventions
    - Base path `/v1` (the service endpoints `/healthz`, `/readyz` and `/openapi.yaml` are at
      the root). Bodies are JSON (`application/json`). Every endpoint that takes a body also
      accepts `application/x-bincode` with the same schema; the byte layout is documented in
      `src/codec.rs` (bincode 2.0.1 serde adapter, `config::standard()`: varint integers,
      little-endian floats, fields in declaration order with no names, so a bincode client
      sends every field, `None` for the optional ones). Any other `Content-Type` is answered
      `415 unsupported_media_type`. Two exceptions: `PUT /v1/maps/{map}/vocabulary` takes
      `text/plain` only (a DBoW2 text vocabulary), and `POST /v1/maps/{map}/vocabulary/train`
      takes an optional JSON body whatever its `Content-Type`.
    - Access control: every `/v1` request carries `Authorization: Bearer <token>` (scheme
      `bearer`); `/healthz`, `/readyz` and `/openapi.yaml` need none, `/metrics` a viewer token
      unless the server runs with `--metrics-public`. Roles: `robot` (create its sessions,
      upload into them, relocalize and retrieve, read its maps), `operator` (everything on its
      maps; creating a map needs a token for all maps), `viewer` (read only), `admin` (tokens,
      the audit log, all maps). A missing, unknown, expired or revoked token is `401
      unauthorized`; a valid token without the right `403 forbidden` — for a map outside the
      token's scope whether or not the map exists (`GET /v1/maps` lists only the maps in
      scope). A token over its rate is answered `429 rate_limited` with `Retry-After`.
    - Long work (vocabulary training and import with the re-indexing they imply) runs as a
      background job: the request is answered `202` with `{"job": "<id>"}` (schema
      `JobAccepted`) and `GET /v1/jobs/{job}` follows it.
    - Errors: HTTP 4xx/5xx with `{"error": {"code": "snake_case_code", "message": "human
      text"}}` (schema `Error`). A rejected request changes nothing that is stored. Besides the
      codes listed per operation, any path not listed here is answered `404 route_not_found`,
      a listed path with a method it does not take `405 method_not_allowed`, and an unexpected
      server failure `500 internal`. While the server starts (it binds its port before it
      loads the store and the in-memory indexes) every path but `/healthz` is answered
      `503 starting` with `Retry-After` (`/readyz` in text: `starting: …`).
    - Ids (`map`, `session`, `keyframe`, point ids) are strings chosen by the server (today
      decimal integers without sign or leading zeros); a path id that cannot exist is simply
      not found (404), and only the id as the server wrote it names a resource: `01` or `+1`
      is not `1`. The exception is `client_id`, chosen by the client for idempotency.
    - Names (a map's `name`, a session's `robot` and `label`) are 1–200 characters, not
      blank, without control characters (newlines included), bidirectional formatting
      characters or zero-width characters (schema `Name`); otherwise `422 invalid_name` or
      `422 invalid_name_character`.
    - A pose is `{"position": [x, y, z], "orientation": [qx, qy, qz, qw]}` (metres; unit
      quaternion, ROS order). A keyframe pose is **T_frame←camera**: it maps camera coordinates
      into the session (or map) frame, i.e. the camera-to-world convention of the TUM RGB-D
      ground truth. Quaternions within 1e-3 of unit norm are normalised, others rejected
      (`422 invalid_quaternion`).
    - Camera frame: x right, y down, z forward (OpenCV). Pixel (0,0) is the centre of the
      top-left pixel, so the image spans [-0.5, width-0.5) × [-0.5, height-0.5).
    - A camera is `{"fx", "fy", "cx", "cy", "width", "height"}` plus optional
      `"distortion": [k1, k2, p1, p2, k3]` (OpenCV radial-tangential). Keypoints are in raw
      pixels.
    - Keypoints: `[[x, y, octave, angle_deg], ...]` (angle −1 when unknown).
      Descriptors: standard base64 of n × 32 bytes (256-bit ORB/BRIEF), in keypoint order.
    - A covariance is 36 numbers, row-major, order (x, y, z, rx, ry, rz), rotation as a tangent
      vector applied on the left: T_true = Exp(δ) · T_est (schema `Covariance`).
    - Numbers are finite: NaN or infinity (possible in bincode) is `422 non_finite_number`;
      `1e999` in JSON is `400 malformed_json`.
    - Limits (all configurable, see the README's settings table): a request's headers must
      arrive within the header timeout (5 s; also the keep-alive idle timeout), or the
      connection is closed without an answer; a body that stalls longer than the body timeout
      (10 s) is `408 body_timeout`; an operation not answered within its time limit
      (relocalize and retrieve 5 s, keyframe uploads and vocabulary imports 120 s, the rest
      30 s) is `503 timeout` with `Retry-After` (a write under way still completes or rolls
      back whole, so retrying a batch is safe); a relocalization that finds its queue full, or
      no free slot within 1 s, is `503 overloaded` with `Retry-After`; at most 10000 keypoints
      per query or keyframe (`422 too_many_keypoints`). At the connection cap (1024, kept
      below the open-file limit) new connections wait to be accepted.
  license:
    name: Apache-2.0
    identifier: Apache-2.0
security:
  - bearer: []
tags:
  - name: access
    description: Access tokens and the audit log (admin).
  - name: service
    description: Health, readiness, metrics, this description and its interactive page (`/docs/`).
  - name: maps
    description: Maps, their sessions and statistics.
  - name: keyframes
    description: Uploading and reading keyframes and trajectories.
  - name: vocabulary
    description: The map's visual vocabulary (bag of words) and place retrieval.
  - name: jobs
    description: Background jobs (vocabulary training and import).
  - name: dashboard
    description: The browser dashboard (`/dashboard`) and the read model its pages call.
  - name: exports
    description: Map points, trajectories, floor plan, pose graph and keyframes as files for other tools.
paths:
  /healthz:
    get:
      security: []
      operationId: healthz
      tags: [service]
      summary: Liveness probe
      description: Answers as long as the process serves HTTP; touches no storage.
      responses:
        '200':
          description: The process is alive; the body is `ok`.
          content:
            text/plain:
              schema:
                type: string
                const: ok
  /readyz:
    get:
      security: []
      operationId: readyz
      tags: [service]
      summary: Readiness probe
      description: |
        Answers `200` once start-up recovery is done (interrupted jobs re-queued or failed, every
        keyframe indexed under its map's active vocabulary) and the store answers a query;
        before that, from the moment the port is bound, `503 starting`.
        While the store refuses writes (disk full, read-only) the answer stays `200` — reads,
        relocalization above all, are still served, and taking the node out of rotation would
        stop robots from relocalizing — but the body says `degraded: storage_full …` or
        `degraded: storage_read_only …` (and `/metrics` has `lifemap_storage_fault`).
      responses:
        '200':
          description: 'The store is reachable; the body is `ready`, or `degraded: <code> …` while writes are refused.'
          content:
            text/plain:
              schema:
                type: string
                pattern: '^(ready|degraded: (storage_full|storage_read_only) .*)$'
        '503':
          description: '`starting: …`: the port is bound but the store and indexes are still loading (start-up recovery has not finished).'
          headers:
            Retry-After:
              description: Seconds to wait before probing again.
              schema:
                type: integer
                minimum: 0
          content:
            text/plain:
              schema:
                type: string
                pattern: '^starting'
        '500':
          $ref: '#/components/responses/Internal'
  /openapi.yaml:
    get:
      security: []
      operationId: openapi
      tags: [service]
      summary: This OpenAPI description
      description: The checked-in `openapi/openapi.yaml`, served verbatim.
      responses:
        '200':
          description: The OpenAPI 3.1 document.
          content:
            application/yaml:
              schema:
                type: string
  /docs:
    get:
      security: []
      operationId: apiPageRedirect
      tags: [service]
      summary: The interactive API page (redirect)
      description: Redirects to `/docs/`, where the page's relative asset paths resolve.
      responses:
        '308':
          description: '`Location: /docs/`.'
          headers:
            Location:
              schema:
                type: string
                const: /docs/
  /docs/:
    get:
      security: []
      operationId: apiPage
      tags: [service]
      summary: The interactive API page (HTML)
      description: |
        Swagger UI over `/openapi.yaml`, embedded in the binary (works offline). "Authorize"
        takes a bearer token, kept in the browser's local storage and sent with "Try it out"
        requests; the page itself holds no data and needs no token.
      responses:
        '200':
          description: The page.
          content:
            text/html:
              schema:
                type: string
  /docs/{file}:
    parameters:
      - name: file
        in: path
        required: true
        description: One of the page's scripts, styles or icons (e.g. `swagger-ui-bundle.js`).
        schema:
          type: string
    get:
      security: []
      operationId: apiPageAsset
      tags: [service]
      summary: A script, style or icon of the API page
      responses:
        '200':
          description: The file.
          content:
            '*/*':
              schema:
                type: string
                format: binary
        '404':
          description: '`route_not_found`: the page has no such file.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
  /metrics:
    get:
      operationId: metrics
      tags: [service]
      summary: Prometheus metrics
      description: |
        Prometheus text exposition format (`text/plain; version=0.0.4`): per map (label `map`)
        the gauges of `GET /v1/maps/{map}/stats` — `lifemap_keyframes`, `lifemap_map_points`,
        `lifemap_posting_entries`, `lifemap_places`, `lifemap_experiences`, `lifemap_sessions`,
        `lifemap_distance_metres`, `lifemap_index_memory_bytes`, `lifemap_reloc_attempts`
        (label `status`) — and the histogram `lifemap_http_request_duration_seconds` by
        `method`, `route` (the matched route template) and `status`.
      responses:
        '200':
          description: The metrics.
          content:
            text/plain:
              schema:
                type: string
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps:
    post:
      operationId: createMap
      tags: [maps]
      summary: Create a map
      requestBody:
        required: true
        description: |
          `application/json`, or `application/x-bincode` with the same schema (layout
          documented in `src/codec.rs`).
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CreateMap'
          application/x-bincode:
            schema:
              $ref: '#/components/schemas/CreateMap'
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '201':
          description: The map was created.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Map'
        '400':
          description: |
            The body cannot be read: `malformed_json` (not JSON), `malformed_bincode`
            (not a bincode `CreateMap`), `unreadable_body` (the transfer failed).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '409':
          description: '`map_name_taken`: another map already has this name.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '413':
          description: '`payload_too_large`: the body exceeds the server''s body limit.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '415':
          description: |
            `unsupported_media_type`: `Content-Type` is neither `application/json` nor
            `application/x-bincode`.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: |
            `invalid_body` (JSON that does not match `CreateMap`), `invalid_name` (the name is
            blank or longer than 200 characters), `invalid_name_character` (the name contains a
            control, bidirectional or zero-width character; see `Name`).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
    get:
      operationId: listMaps
      tags: [maps]
      summary: List maps
      responses:
        '200':
          description: Every map, by id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapList'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: getMap
      tags: [maps]
      summary: Get a map
      responses:
        '200':
          description: The map.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Map'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
    delete:
      operationId: deleteMap
      tags: [maps]
      summary: Delete a map
      description: Deletes the map with all its sessions, keyframes, points and indexes, in one transaction.
      responses:
        '204':
          description: The map and everything in it are gone.
        '404':
          $ref: '#/components/responses/MapNotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/stats:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: mapStats
      tags: [maps]
      summary: Map sizes
      responses:
        '200':
          description: Row counts and stored bytes of the map.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapStats'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/settings:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: getSettings
      tags: [maps]
      summary: The map's lifelong settings
      description: |
        Culling thresholds, the place grid, the novelty gate and the dashboard's query budget.
        A map that never set them has the defaults.
      responses:
        '200':
          description: The settings.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapSettings'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
    put:
      operationId: putSettings
      tags: [maps]
      summary: Replace the map's lifelong settings
      description: |
        Every field is optional (missing ones take their defaults); unknown fields are rejected.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/MapSettings'
          application/x-bincode:
            schema:
              $ref: '#/components/schemas/MapSettings'
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '200':
          description: The settings now in force.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapSettings'
        '400':
          description: '`malformed_json`, `malformed_bincode` or `unreadable_body`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '413':
          description: '`payload_too_large`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '415':
          description: '`unsupported_media_type`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: |
            `invalid_body` (not a `MapSettings`), `invalid_settings` (a value out of range, e.g.
            `redundancy_threshold` outside (0, 1], a non-positive cell size or budget).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/cull:
    parameters:
      - $ref: '#/components/parameters/Map'
    post:
      operationId: cull
      tags: [maps]
      summary: Cull redundant keyframes
      description: |
        ORB-SLAM's rule: a keyframe is redundant when at least `redundancy_threshold` (0.9) of
        its map points are each seen by at least `min_other_observers` (3) other keyframes.
        Candidates are checked one at a time, each seeing the removals before it; the last
        keyframe witnessing an experience of a place is never removed. Removal deletes the
        keyframe, its BoW row and postings, lowers observer counts and deletes points left
        without observers, in one transaction. With `dry_run` the same plan is reported and
        nothing changes. The body is optional (no body: every keyframe, the map's thresholds).
      requestBody:
        required: false
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CullRequest'
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '200':
          description: The culling report.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/CullReport'
        '400':
          description: '`malformed_json`, `malformed_bincode` or `unreadable_body`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '413':
          description: '`payload_too_large`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '415':
          description: '`unsupported_media_type`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: '`invalid_body` or `invalid_settings` (the `policy` given is out of range).'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/merge:
    parameters:
      - $ref: '#/components/parameters/Map'
    post:
      operationId: merge
      tags: [jobs]
      summary: Merge sessions into the map frame
      description: |
        Starts a background job (`GET /v1/jobs/{job}` for progress and the report). Every
        keyframe of each listed session is relocalized against the map-frame keyframes (and
        against its own earlier path for intra-session loops); a session's alignment is accepted
        only when at least 3 closures agree within 0.5 m / 5°; one pose graph over every
        involved session (odometry, consensus closures with Dynamic Covariance Scaling, gauge
        prior) is optimised; keyframe poses, landmark positions (with their first observer) and
        `map_from_session` are written in one transaction, and the merged sessions' state
        becomes `merged`. A session that cannot be connected is reported `unconnected` and left
        as it was. The report (`report.merge`) lists closures tried / verified / used / rejected
        by consistency, per-session alignment and seam gaps, graph cost before / after,
        down-weighted loop factors and, with `ground_truth`, ATE before / after.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/MergeRequest'
          application/x-bincode:
            schema:
              $ref: '#/components/schemas/MergeRequest'
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '202':
          description: The merge job was queued.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobAccepted'
        '400':
          description: '`malformed_json`, `malformed_bincode` or `unreadable_body`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapOrSessionNotFound'
        '409':
          description: '`vocabulary_missing`: closures are found by relocalization, which needs the map''s vocabulary.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '413':
          description: '`payload_too_large`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '415':
          description: '`unsupported_media_type`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: |
            `invalid_body` (not a `MergeRequest`), `invalid_sessions` (no session, more than 64,
            or one listed twice), `invalid_quaternion` / `non_finite_number` in a ground-truth
            pose.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/sessions:
    parameters:
      - $ref: '#/components/parameters/Map'
    post:
      operationId: createSession
      tags: [maps]
      summary: Open a session
      description: |
        Opens a recording session of one robot. The first session of a map defines the map
        frame (`in_map_frame: true`, `map_from_session` the identity); later sessions live in
        their own frame until they are merged (or anchored by relocalization).
      requestBody:
        required: true
        description: |
          `application/json`, or `application/x-bincode` with the same schema (layout
          documented in `src/codec.rs`).
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CreateSession'
          application/x-bincode:
            schema:
              $ref: '#/components/schemas/CreateSession'
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '201':
          description: The session was opened (`state` is `open`).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Session'
        '400':
          description: |
            The body cannot be read: `malformed_json` (not JSON), `malformed_bincode`
            (not a bincode `CreateSession`), `unreadable_body` (the transfer failed).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '413':
          description: '`payload_too_large`: the body exceeds the server''s body limit.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '415':
          description: |
            `unsupported_media_type`: `Content-Type` is neither `application/json` nor
            `application/x-bincode`.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: |
            `invalid_body` (JSON that does not match `CreateSession`), `invalid_name` (`robot`
            or `label` is blank or longer than 200 characters), `invalid_name_character`
            (`robot` or `label` contains a control, bidirectional or zero-width character).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
    get:
      operationId: listSessions
      tags: [maps]
      summary: List the sessions of a map
      responses:
        '200':
          description: Every session of the map, by id.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/SessionList'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/sessions/{session}:
    parameters:
      - $ref: '#/components/parameters/Map'
      - $ref: '#/components/parameters/Session'
    get:
      operationId: getSession
      tags: [maps]
      summary: Get a session
      responses:
        '200':
          description: The session.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Session'
        '404':
          $ref: '#/components/responses/MapOrSessionNotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/sessions/{session}/close:
    parameters:
      - $ref: '#/components/parameters/Map'
      - $ref: '#/components/parameters/Session'
    post:
      operationId: closeSession
      tags: [maps]
      summary: Close a session
      description: |
        Takes no body. An `open` session becomes `closed` and accepts no more keyframes.
        Idempotent: closing a `closed` session changes nothing, and a `merged` session stays
        `merged`.
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '200':
          description: The session after closing.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Session'
        '404':
          $ref: '#/components/responses/MapOrSessionNotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/sessions/{session}/keyframes:
    parameters:
      - $ref: '#/components/parameters/Map'
      - $ref: '#/components/parameters/Session'
    post:
      operationId: uploadKeyframes
      tags: [keyframes]
      summary: Upload a batch of keyframes
      description: |
        The whole batch is one transaction: either all of it is stored or none. A keyframe
        whose `client_id` this session already stored is a no-op (idempotent retry) and is
        reported in `duplicates`, never stored twice.

        Per keypoint, its 3-D point is the landmark it observes (`landmarks[i]`, whose position
        is in this batch's `points` or was given by an earlier batch of the session), else the
        point back-projected from `depth[i]`, else none (the keypoint is used for retrieval
        only). A depth point is not stored as a map point row: the depth itself (as a 32-bit
        float) is stored with its keyframe, and the point is `pose · back_project(keypoint,
        depth)`, relative to the keyframe (so it moves with the keyframe when sessions are
        merged). It gets no map point id and is not counted in `MapStats.map_points`; read it
        back in `Keyframe.depth`.

        When the map has an active vocabulary, the keyframes are indexed for retrieval (bag of
        words and postings) in the same transaction. Without one they are stored but not
        indexed, and once the map holds at least 50 keyframes and 50 000 descriptors the server
        starts a `vocabulary_train` job by itself (k = 10, automatic depth; see
        `POST /v1/maps/{map}/vocabulary/train`), which indexes them all.
      requestBody:
        required: true
        description: |
          `application/json`, or `application/x-bincode`: the same `KeyframeBatch` schema
          encoded with bincode; the layout is documented in `src/codec.rs` (every field is
          sent, optional ones as `None`; descriptors stay base64 strings). NaN and infinity
          can only be sent in bincode, and are rejected (`non_finite_number`).
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/KeyframeBatch'
          application/x-bincode:
            schema:
              $ref: '#/components/schemas/KeyframeBatch'
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '200':
          description: The batch was stored (or was entirely duplicates).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BatchResult'
        '400':
          description: |
            The body cannot be read: `malformed_json` (not JSON, including numbers out of
            range such as `1e999`), `malformed_bincode` (not a bincode `KeyframeBatch`, or
            trailing bytes), `invalid_base64` (`descriptors` is not standard base64),
            `unreadable_body` (the transfer failed).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapOrSessionNotFound'
        '409':
          description: |
            `session_not_open` (the session is `closed` or `merged` and accepts no keyframes),
            `map_full` (the map has used all 2^32 point ids).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '413':
          description: '`payload_too_large`: the body exceeds the server''s body limit (16 MiB by default).'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '415':
          description: |
            `unsupported_media_type`: `Content-Type` is neither `application/json` nor
            `application/x-bincode`.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: |
            Well-formed but not acceptable; nothing is stored:
            - `invalid_body`: JSON that does not match `KeyframeBatch` (missing field, wrong
              type, wrong array length, negative or fractional integer);
            - `batch_too_large`: more keyframes than the server's `max_batch` (1000 by default);
            - `duplicate_client_id`: one `client_id` twice in the batch;
            - `invalid_client_id`: a `client_id` empty or longer than 128 bytes;
            - `non_finite_number`: NaN or infinity in a timestamp, pose, camera, keypoint,
              depth or point position;
            - `invalid_quaternion`: an orientation whose norm is not within 1e-3 of 1;
            - `invalid_camera`: `fx` or `fy` not positive, or `width` or `height` zero;
            - `too_many_keypoints`: more keypoints in one keyframe than the server's
              `max_keypoints` (10000 by default);
            - `keypoint_outside_image`: a keypoint outside [-0.5, width-0.5) × [-0.5, height-0.5);
            - `invalid_keypoint`: an octave that is not an integer 0–255, or an angle that is
              neither −1 nor within [0, 360];
            - `descriptor_length_mismatch`: `descriptors` does not decode to 32 bytes per
              keypoint;
            - `landmarks_length_mismatch` / `depth_length_mismatch`: `landmarks` / `depth`
              does not have one entry per keypoint;
            - `invalid_landmark`: a landmark or point id beyond 2^63 − 1;
            - `invalid_depth`: a depth that is not positive;
            - `duplicate_point`: one point id twice in `points`;
            - `unknown_landmark`: a keyframe observes a landmark that has no position in this
              batch's `points` nor in the session.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '503':
          $ref: '#/components/responses/UnavailableOrReadOnly'
        '500':
          $ref: '#/components/responses/Internal'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/sessions/{session}/trajectory:
    parameters:
      - $ref: '#/components/parameters/Map'
      - $ref: '#/components/parameters/Session'
    get:
      operationId: trajectory
      tags: [keyframes]
      summary: Keyframe poses of a session
      description: |
        The poses (T_map←camera) of the session's stored keyframes, ordered by timestamp, in
        the map frame; while the session is not in the map frame (`in_map_frame: false`) they
        are in the session frame. With an `Accept` header containing `text/plain` the answer is
        the TUM trajectory format instead of JSON.
      responses:
        '200':
          description: |
            JSON by default. `text/plain` (when asked for with `Accept: text/plain`): a header
            line `# timestamp tx ty tz qx qy qz qw`, then one line per keyframe with those
            eight numbers separated by single spaces (timestamp and position with 6 decimals,
            quaternion with 9).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Trajectory'
            text/plain:
              schema:
                type: string
              example: |
                # timestamp tx ty tz qx qy qz qw
                1305031102.175304 0.000000 0.000000 0.000000 0.000000000 0.000000000 0.000000000 1.000000000
        '404':
          $ref: '#/components/responses/MapOrSessionNotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/keyframes/{keyframe}:
    parameters:
      - $ref: '#/components/parameters/Map'
      - $ref: '#/components/parameters/Keyframe'
    get:
      operationId: getKeyframe
      tags: [keyframes]
      summary: Get a keyframe as stored
      responses:
        '200':
          description: The keyframe.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Keyframe'
        '404':
          description: '`map_not_found` (no such map), `keyframe_not_found` (the map has no such keyframe).'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/vocabulary:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: getVocabulary
      tags: [vocabulary]
      summary: The map's active vocabulary
      description: |
        The vocabulary retrieval currently uses. While a training or import job runs, this is
        still the previous vocabulary (or 404 if there was none): the new one is swapped in
        only when the job has re-indexed every keyframe.
      responses:
        '200':
          description: The active vocabulary.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Vocabulary'
        '404':
          $ref: '#/components/responses/MapOrVocabularyNotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
    put:
      operationId: importVocabulary
      tags: [vocabulary]
      summary: Import a DBoW2 text vocabulary
      description: |
        Replaces the map's vocabulary with a DBoW2 / ORB-SLAM text vocabulary (the `ORBvoc.txt`
        format written by DBoW2's `saveToTextFile`):
        - first line `k L scoring weighting`: branching factor k (2–255), depth L (1–16),
          DBoW2 scoring type (0 L1, 1 L2, 2 χ², 3 KL, 4 Bhattacharyya, 5 dot product) and
          weighting type (0 TF-IDF, 1 TF, 2 IDF, 3 binary);
        - then one line per tree node except the root, node ids 1, 2, … in file order:
          `parent is_leaf d0 … d31 weight`: the parent's node id (0 is the root, and a parent
          comes before its children), `1` for a leaf (a word) or `0`, the 32 bytes of the
          node's ORB descriptor as decimal integers 0–255 (OpenCV byte order), and the word's
          weight (finite, not negative).

        Blank lines are skipped; any other problem is `422 invalid_vocabulary` with the 1-based
        line number in the message. The file is parsed before anything is queued; the answer is
        then a `vocabulary_import` job that stores the vocabulary, re-indexes every stored
        keyframe under it and then swaps it in (the bag-of-words vectors and postings of the
        previous vocabulary are dropped). Retrieval scores with DBoW2's L1 score.
      requestBody:
        required: true
        description: The vocabulary as UTF-8 text, at most the server's vocabulary limit (256 MiB by default; ORB-SLAM's `ORBvoc.txt` is about 145 MB).
        content:
          text/plain:
            schema:
              type: string
              minLength: 1
            example: |
              2 1  0 0
              0 1 252 188 188 242 169 109 85 143 187 191 164 25 222 255 72 27 129 215 237 16 58 111 219 51 219 211 85 127 192 112 134 34  0.693147
              0 1 3 67 67 13 86 146 170 112 68 64 91 230 33 0 183 228 126 40 18 239 197 144 36 204 32 172 44 85 170 128 63 121  0.693147
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '202':
          description: The vocabulary parsed; the import job is queued.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobAccepted'
        '400':
          description: '`invalid_utf8` (the body is not UTF-8 text), `unreadable_body` (the transfer failed).'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '413':
          description: '`payload_too_large`: the body exceeds the server''s vocabulary limit (256 MiB by default).'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '415':
          description: '`unsupported_media_type`: `Content-Type` is not `text/plain` (parameters such as `; charset=utf-8` are allowed).'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: |
            `invalid_vocabulary`: not a valid DBoW2 text vocabulary (a missing, extra or invalid
            token, a header out of range, a parent that is a leaf or comes after its child,
            non-consecutive children, more than k children, a tree deeper than L, an inner node
            without children, no words); the message names the line. `degenerate_vocabulary`:
            the weighting is TF-IDF or IDF and every word's weight is 0 (what training on one
            image gives), so the vocabulary cannot rank keyframes.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/vocabulary/train:
    parameters:
      - $ref: '#/components/parameters/Map'
    post:
      operationId: trainVocabulary
      tags: [vocabulary]
      summary: Train a vocabulary on the map's descriptors
      description: |
        Queues a `vocabulary_train` job: hierarchical k-means (k-majority on binary
        descriptors) over the descriptors of up to 2000 keyframes sampled evenly over the map;
        the job then stores the vocabulary, re-indexes every stored keyframe under it, and
        only then swaps it in (the bag-of-words vectors and postings of the previous vocabulary
        are dropped). The job fails (`state: failed`, `report.error`) when the map has fewer
        than 10 · k descriptors, descriptors in fewer than 2 keyframes (with one training image
        every word's idf ln(N / n) is 0), or when every trained word's idf is 0.

        Without `levels`, the depth is automatic: the deepest L ≤ 6 with k^L ≤ descriptors / 5
        (about five training descriptors per word), and at least 2.

        A new map starts on the generic vocabulary lifemap ships (`source: generic`; unless
        the server runs with `--generic-vocabulary false`), so it is indexed and answers from
        its first keyframe. Automatic training: a map without a vocabulary of its own (none, or
        the generic one) gets one trained by itself (k = 10, automatic depth) after an upload
        that brings it to at least 50 keyframes and 50 000 descriptors, unless a training job
        is already queued or running; its re-index moves every keyframe to the new vocabulary.
        A map with no vocabulary at all stores uploads without indexing them until then.
      requestBody:
        required: false
        description: |
          Optional JSON (read as JSON whatever the `Content-Type`; an empty or all-whitespace
          body means `{}`). Both fields are optional.
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/TrainVocabulary'
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '202':
          description: The training job is queued.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/JobAccepted'
        '400':
          description: '`malformed_json` (the body is neither empty nor JSON), `unreadable_body` (the transfer failed).'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '413':
          description: '`payload_too_large`: the body exceeds the server''s body limit.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: |
            `invalid_body` (JSON that does not match `TrainVocabulary`, e.g. a negative or
            fractional `k`), `invalid_vocabulary_shape` (`k` not within 2–64, or `levels` not
            within 1–8).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/vocabulary/export:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: exportVocabulary
      tags: [vocabulary]
      summary: The active vocabulary as DBoW2 text
      description: |
        The active vocabulary in the DBoW2 / ORB-SLAM text format accepted by
        `PUT /v1/maps/{map}/vocabulary`, byte for byte as DBoW2's `saveToTextFile` writes it
        (two spaces after L in the header, a space after every descriptor byte, the weight
        printed like C `%g`). Importing the export of a map and exporting again gives the same
        bytes.
      responses:
        '200':
          description: The vocabulary text.
          content:
            text/plain:
              schema:
                type: string
        '404':
          $ref: '#/components/responses/MapOrVocabularyNotFound'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/relocalize:
    parameters:
      - $ref: '#/components/parameters/Map'
    post:
      operationId: relocalize
      tags: [vocabulary]
      summary: Relocalize one camera frame in the map frame
      description: |
        One frame's features in, its pose in the map frame out (`T_map←camera`), or an honest
        "not here". Pipeline: bag of words → grouped retrieval (top places with covisible
        neighbours) → Hamming matching against the places' 3-D points (a match must beat every
        point more than 0.5 m away, so look-alike racks veto each other) → P3P + LO-RANSAC with
        the budget k = ⌈log(1−P)/log(1−wˢ)⌉ → Levenberg–Marquardt refinement → binomial inlier
        gate (false-accept probability < 1e-3 and ≥ 15 inliers) → ambiguity test against the
        best hypothesis at a different place (> 1 m or 10° away) → optional χ²(6) prior gate at
        99 %. Only keyframes whose session is in the map frame answer. Every attempt is logged
        (status, region = 5 m grid cell, inliers, latency). Status is one of `localized`,
        `not_localized`, `ambiguous`, `rejected_by_prior`; `pose` and `covariance` are present
        only when `localized`.

        New maps: a map without a vocabulary and with at most `--verify-all-max-keyframes`
        keyframes (0 by default: off, as it is not yet precise on aliased maps) skips retrieval: every keyframe in the map frame is a place,
        matched by brute force and verified under the same gates (`retrieval.exhaustive` is
        `true`). A map with a vocabulary always uses retrieval (cheaper at every size measured,
        docs/BENCHMARKS.md).

        From an image: send a PNG or JPEG (`Content-Type: image/png` or `image/jpeg`) with the
        camera as query parameters (`fx`, `fy`, `cx`, `cy`; optional OpenCV distortion `k1`,
        `k2`, `p1`, `p2`, `k3`, missing ones 0; width and height are the image's). The server
        decodes it, extracts ORB features (1000 features, 8 levels, the defaults of
        `lifemap::orb::OrbConfig`) on the relocalization pool and answers as for those
        features; the answer adds `features` (keypoints extracted) and `timings_us.orb`. The
        query parameters are ignored for feature bodies.

        Echo: the request's optional `timestamp` (the frame's time) and `frame_id` (the
        client's id of the frame: body fields, or query parameters of an image request) are
        returned unchanged in the answer, each only when it was sent, so a robot can match an
        answer to its frame. A bincode body may end before `timestamp` and `frame_id` (the
        layout before they existed): it is read as if both were `None`.
      parameters:
        - name: fx
          in: query
          required: false
          description: Image requests only (required there), focal length x in pixels.
          schema:
            type: number
        - name: fy
          in: query
          required: false
          description: Image requests only (required there), focal length y in pixels.
          schema:
            type: number
        - name: cx
          in: query
          required: false
          description: Image requests only (required there), principal point x in pixels.
          schema:
            type: number
        - name: cy
          in: query
          required: false
          description: Image requests only (required there), principal point y in pixels.
          schema:
            type: number
        - name: k1
          in: query
          required: false
          description: Image requests only, radial distortion k1 (0 when absent).
          schema:
            type: number
        - name: k2
          in: query
          required: false
          description: Image requests only, radial distortion k2 (0 when absent).
          schema:
            type: number
        - name: p1
          in: query
          required: false
          description: Image requests only, tangential distortion p1 (0 when absent).
          schema:
            type: number
        - name: p2
          in: query
          required: false
          description: Image requests only, tangential distortion p2 (0 when absent).
          schema:
            type: number
        - name: k3
          in: query
          required: false
          description: Image requests only, radial distortion k3 (0 when absent).
          schema:
            type: number
        - name: timestamp
          in: query
          required: false
          description: Image requests only, the frame's time (unix seconds), echoed back.
          schema:
            type: number
        - name: frame_id
          in: query
          required: false
          description: Image requests only, as `frame_id` of the JSON body (echoed back).
          schema:
            $ref: '#/components/schemas/FrameId'
        - name: session
          in: query
          required: false
          description: Image requests only, as `session` of the JSON body.
          schema:
            type: string
      requestBody:
        required: true
        description: |
          `application/json`, or `application/x-bincode` with the same schema (layout
          documented in `crates/wire/src/bincode.rs`), or a PNG / JPEG image with the camera as query
          parameters.
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/RelocalizeRequest'
          application/x-bincode:
            schema:
              $ref: '#/components/schemas/RelocalizeRequest'
          image/png:
            schema:
              type: string
              contentMediaType: image/png
          image/jpeg:
            schema:
              type: string
              contentMediaType: image/jpeg
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '200':
          description: The answer (also when it is "not here").
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RelocalizeResponse'
        '400':
          description: |
            The body cannot be read: `malformed_json`, `malformed_bincode`, `invalid_base64`,
            `unreadable_body`. Image requests: `missing_camera` (fx, fy, cx or cy absent),
            `invalid_query` (a query parameter is unknown or not a number, or the timestamp is
            not finite), `invalid_image` (not a decodable 8-bit PNG / JPEG, or wider or taller
            than 8192 pixels).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          description: '`map_not_found`, or `session_not_found` for the optional `session`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '409':
          description: '`vocabulary_missing`: the map has no vocabulary yet and more keyframes than `--verify-all-max-keyframes`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '413':
          description: '`payload_too_large`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '415':
          description: '`unsupported_media_type`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: |
            `invalid_body`, `invalid_camera`, `keypoint_outside_image`, `invalid_keypoint`,
            `descriptor_length_mismatch`, `invalid_quaternion` / `non_finite_number` (prior pose),
            `invalid_covariance` (prior covariance not 36 finite numbers), `too_many_keypoints`
            (more than the server's `max_keypoints`, 10000 by default), `invalid_query` (the
            pipeline rejected the query), `invalid_frame_id` (empty, longer than 128
            characters, or with a control, bidirectional or zero-width character),
            `non_finite_number` (`timestamp`).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '503':
          $ref: '#/components/responses/Unavailable'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/retrieve:
    parameters:
      - $ref: '#/components/parameters/Map'
    post:
      operationId: retrieve
      tags: [vocabulary]
      summary: Place retrieval for a query image
      description: |
        Diagnosis of the retrieval stage alone: the query's descriptors are turned into a
        bag-of-words vector under the active vocabulary and scored against the map's indexed
        keyframes (DBoW2 L1 score). Nothing is stored.
      requestBody:
        required: true
        description: |
          `application/json`, or `application/x-bincode` with the same schema (layout
          documented in `src/codec.rs`; bincode sends `keypoints` as a possibly empty list).
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/RetrieveRequest'
          application/x-bincode:
            schema:
              $ref: '#/components/schemas/RetrieveRequest'
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '200':
          description: The candidates (possibly none).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RetrieveResponse'
        '400':
          description: |
            The body cannot be read: `malformed_json` (not JSON), `malformed_bincode` (not a
            bincode `RetrieveRequest`), `invalid_base64` (`descriptors` is not standard
            base64), `unreadable_body` (the transfer failed).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '409':
          description: |
            `vocabulary_missing`: the map has no vocabulary yet (train or import one; it is
            trained automatically once enough keyframes are stored).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '413':
          description: '`payload_too_large`: the body exceeds the server''s body limit (16 MiB by default).'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '415':
          description: |
            `unsupported_media_type`: `Content-Type` is neither `application/json` nor
            `application/x-bincode`.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: |
            `invalid_body` (JSON that does not match `RetrieveRequest`), `invalid_top` (`top`
            not within 1–1000), `descriptor_length_mismatch` (`descriptors` does not decode to
            32 bytes per keypoint or, without `keypoints`, to a multiple of 32 bytes),
            `too_many_keypoints` (more keypoints, or without them descriptors, than the
            server's `max_keypoints`, 10000 by default).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '503':
          $ref: '#/components/responses/Unavailable'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/jobs/{job}:
    parameters:
      - $ref: '#/components/parameters/Job'
    get:
      operationId: getJob
      tags: [jobs]
      summary: Follow a background job
      description: |
        Jobs run in the background one at a time per server, in the order they were queued.
        A job that a previous server process left `queued` or `running` is marked `failed` when
        the server starts (jobs are never silently lost).
      responses:
        '200':
          description: The job.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Job'
        '404':
          description: '`job_not_found`: no job has this id (including ids not of the form `<map>-<n>`).'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/tokens:
    post:
      operationId: createToken
      tags: [access]
      summary: Create an access token (admin)
      description: |
        The secret (`token`) is in this answer only: the server keeps its SHA-256, never the
        secret. Send it as `Authorization: Bearer <token>`.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/CreateToken'
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '201':
          description: The token, with its secret shown once.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/CreatedToken'
        '400':
          description: '`malformed_json` (not JSON), `unreadable_body` (the transfer failed).'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '413':
          description: '`payload_too_large`: the body exceeds the server''s body limit.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '415':
          description: '`unsupported_media_type`: the body must be `application/json`.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: |
            `invalid_body` (JSON that does not match `CreateToken`), `invalid_role` (not robot,
            operator, viewer or admin), `invalid_scope` (`maps` is neither `"*"` nor a non-empty
            list of map ids; an admin token's must be `"*"`), `invalid_expiry` (`expires_at` is
            not in the future), `invalid_name`, `invalid_name_character` (see `Name`).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
    get:
      operationId: listTokens
      tags: [access]
      summary: List access tokens (admin)
      description: Every token ever created, oldest first, without secrets.
      responses:
        '200':
          description: The tokens.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/TokenList'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/tokens/{token}:
    parameters:
      - $ref: '#/components/parameters/Token'
    delete:
      operationId: revokeToken
      tags: [access]
      summary: Revoke an access token (admin)
      description: From now on the token is answered `401`. Revoking a revoked token is a no-op.
      responses:
        '204':
          description: The token is revoked.
        '404':
          description: '`token_not_found`: no token has this id.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '503':
          $ref: '#/components/responses/StorageReadOnly'
        '507':
          $ref: '#/components/responses/StorageFull'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/audit:
    get:
      operationId: auditLog
      tags: [access]
      summary: The audit log (admin)
      description: |
        Every operator and admin request that may change data (everything but reads,
        relocalization and retrieval), with its outcome, newest first; also the token commands
        of `lifemap token`. Page with `before` (the `next_before` of the previous page).
      parameters:
        - name: limit
          in: query
          required: false
          description: Entries per page (default 100).
          schema:
            type: integer
            minimum: 1
            maximum: 1000
        - name: before
          in: query
          required: false
          description: Only entries with an id below this one.
          schema:
            type: integer
      responses:
        '200':
          description: A page of the audit log.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/AuditPage'
        '400':
          description: '`invalid_query`: `limit` or `before` is not an integer.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '422':
          description: '`invalid_limit`: `limit` is outside 1–1000.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/dashboard:
    get:
      operationId: fleetDashboard
      tags: [dashboard]
      summary: The fleet's maps for the dashboard
      description: |
        Every map the token may see (viewer and above), with its sizes and its relocalization
        success over the last hour and day. Read by the `/dashboard` page.
      responses:
        '200':
          description: The maps.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Fleet'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
        '500':
          $ref: '#/components/responses/Internal'
  /v1/maps/{map}/dashboard:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: mapDashboard
      tags: [dashboard]
      summary: What a map's dashboard page draws
      description: |
        The floor plan (map-frame keyframe positions, at most 5 000 points: beyond, every
        `stride`-th keyframe of each session), keyframes against distance per session, the last
        24 h of relocalization attempts in 48 bins (outcomes and latency percentiles) and the
        newest 20 jobs. Sizes and per-region success are `GET /v1/maps/{map}/stats`.
      responses:
        '200':
          description: The page's series.
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapDashboard'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
        '500':
          $ref: '#/components/responses/Internal'
  /dashboard:
    get:
      security: []
      operationId: dashboardPage
      tags: [dashboard]
      summary: The dashboard (HTML)
      description: |
        The fleet page. Every dashboard page is the same static shell (embedded in the binary);
        its script reads the API with a viewer token given once as `#token=…` in the URL
        fragment (never sent to the server) or typed into the page, kept in the tab's
        sessionStorage. The shell itself holds no data, so it needs no token.
      responses:
        '200':
          description: The page.
          content:
            text/html:
              schema:
                type: string
  /dashboard/app.js:
    get:
      security: []
      operationId: dashboardScript
      tags: [dashboard]
      summary: The dashboard's script
      responses:
        '200':
          description: The script.
          content:
            text/javascript:
              schema:
                type: string
  /dashboard/app.css:
    get:
      security: []
      operationId: dashboardStyle
      tags: [dashboard]
      summary: The dashboard's style sheet
      responses:
        '200':
          description: The style sheet.
          content:
            text/css:
              schema:
                type: string
  /dashboard/maps/{map}:
    parameters:
      - name: map
        in: path
        required: true
        schema:
          type: string
    get:
      security: []
      operationId: mapDashboardPage
      tags: [dashboard]
      summary: One map's dashboard page (HTML)
      description: The page shell; an unknown map is shown as such by the page (the shell is 200).
      responses:
        '200':
          description: The page.
          content:
            text/html:
              schema:
                type: string
  /dashboard/maps/{map}/jobs/{job}:
    parameters:
      - name: map
        in: path
        required: true
        schema:
          type: string
      - name: job
        in: path
        required: true
        schema:
          type: string
    get:
      security: []
      operationId: jobDashboardPage
      tags: [dashboard]
      summary: A job's page, e.g. a merge report (HTML)
      responses:
        '200':
          description: The page.
          content:
            text/html:
              schema:
                type: string
  /v1/maps/{map}/export/points.ply:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: exportPoints
      tags: [exports]
      summary: Map points as PLY
      description: |
        Binary little-endian PLY (`x y z` float in the map frame, metres; `red green blue` uchar) of
        the sessions in the map frame: every map point once, and every point made from depth
        (`pose · back_project(u, v, depth)`). Points are coloured by session, or with
        `color=experience` by the experience of the first keyframe (in id order) observing the point
        (grey when it witnesses none). Sessions not in the map frame are left out.
      parameters:
        - name: color
          in: query
          required: false
          description: '`session` (default) or `experience`.'
          schema:
            type: string
            enum: [session, experience]
      responses:
        '200':
          description: The file, streamed (no Content-Length); an error after the first byte ends the transfer early.
          content:
            application/octet-stream:
              schema:
                type: string
                format: binary
        '400':
          description: '`invalid_query`: a query parameter this export does not take, or a bad value.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '503':
          description: |
            `export_busy` (with `Retry-After`): two exports or backups are already streaming
            (each holds a database read connection while its client reads).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/export/trajectories.tum:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: exportTrajectories
      tags: [exports]
      summary: Keyframe trajectories as TUM
      description: |
        `timestamp tx ty tz qx qy qz qw` per keyframe (T_map←camera, numbers in shortest round-trip
        decimal), after a header line `# timestamp tx ty tz qx qy qz qw`. Without `session`: every
        session in the map frame, each block preceded by a comment line `# session <id> frame map`
        (TUM readers skip `#` lines). With `session`: that session only, in the map frame, or in its
        own frame (`frame session`) while it is not in the map frame.
      parameters:
        - name: session
          in: query
          required: false
          description: Only this session.
          schema:
            type: string
      responses:
        '200':
          description: The file, streamed (no Content-Length); an error after the first byte ends the transfer early.
          content:
            text/plain:
              schema:
                type: string
                format: binary
        '400':
          description: '`invalid_query`: a query parameter this export does not take, or a bad value.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapOrSessionNotFound'
        '503':
          description: |
            `export_busy` (with `Retry-After`): two exports or backups are already streaming
            (each holds a database read connection while its client reads).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/export/floorplan.geojson:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: exportFloorplan
      tags: [exports]
      summary: Floor plan as GeoJSON-like JSON
      description: |
        A FeatureCollection in the map frame's metres `(x, y)` — a local metric frame, **not WGS84**
        longitude/latitude (a foreign member `lifemap` says so): one `LineString` per session in the
        map frame (keyframe positions by timestamp; a `Point` for a single keyframe) with properties
        `kind: trajectory`, `session`, `keyframes`; one `Point` per place at the centre of its floor
        cell with `kind: place`, `place`, `cell`, `heading_bin`, `experiences`, `visits`.
      responses:
        '200':
          description: The file, streamed (no Content-Length); an error after the first byte ends the transfer early.
          content:
            application/geo+json:
              schema:
                type: object
                description: A GeoJSON-like FeatureCollection in the map frame (x, y metres; not WGS84).
                required: [type, features]
                properties:
                  type:
                    const: FeatureCollection
                  features:
                    type: array
                    items:
                      type: object
                      required: [type, geometry, properties]
                      properties:
                        type:
                          const: Feature
                        geometry:
                          type: object
                          required: [type, coordinates]
                        properties:
                          type: object
        '400':
          description: '`invalid_query`: a query parameter this export does not take, or a bad value.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '503':
          description: |
            `export_busy` (with `Retry-After`): two exports or backups are already streaming
            (each holds a database read connection while its client reads).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/export/posegraph.g2o:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: exportPoseGraph
      tags: [exports]
      summary: The pose graph as g2o
      description: |
        `VERTEX_SE3:QUAT <keyframe> x y z qx qy qz qw` per keyframe of the sessions in the map frame
        (T_map←camera), `EDGE_SE3:QUAT` between consecutive keyframes of a session (by timestamp)
        measuring T_a⁻¹·T_b of the session-frame poses with the merge's odometry information matrix
        (upper triangle, translation first), and `FIX` on each session's first keyframe. Each edge
        follows its second vertex. Loop closures are not stored, so they are not in the file.
      responses:
        '200':
          description: The file, streamed (no Content-Length); an error after the first byte ends the transfer early.
          content:
            text/plain:
              schema:
                type: string
                format: binary
        '400':
          description: '`invalid_query`: a query parameter this export does not take, or a bad value.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '503':
          description: |
            `export_busy` (with `Retry-After`): two exports or backups are already streaming
            (each holds a database read connection while its client reads).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/maps/{map}/export/kapture.tar:
    parameters:
      - $ref: '#/components/parameters/Map'
    get:
      operationId: exportKapture
      tags: [exports]
      summary: Keyframes as a kapture 1.1 tree (tar)
      description: |
        A ustar archive with `sensors/sensors.txt` (a camera per session and intrinsics: PINHOLE,
        OPENCV or FULL_OPENCV), `sensors/records_camera.txt`, `sensors/trajectories.txt`
        (world→device, i.e. T_camera←map), `reconstruction/keypoints/orb/keypoints.txt` with one
        `<image>.kpt` per keyframe (float32 × 4: x, y, octave, angle) and
        `reconstruction/descriptors/orb/descriptors.txt` with one `<image>.desc` (uint8 × 32,
        hamming), for the sessions in the map frame. Timestamps are keyframe ids; image paths are
        `s<session>/<keyframe>.jpg` but no images are stored, so `records_data/`, `points3d.txt` and
        `observations.txt` are absent.
      responses:
        '200':
          description: The file, streamed (no Content-Length); an error after the first byte ends the transfer early.
          content:
            application/x-tar:
              schema:
                type: string
                format: binary
        '400':
          description: '`invalid_query`: a query parameter this export does not take, or a bad value.'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '404':
          $ref: '#/components/responses/MapNotFound'
        '503':
          description: |
            `export_busy` (with `Retry-After`): two exports or backups are already streaming
            (each holds a database read connection while its client reads).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
  /v1/admin/backup:
    post:
      operationId: backup
      tags: [access]
      summary: A consistent copy of the whole database (admin)
      description: |
        Streams an SQLite file made by `VACUUM INTO` (one read snapshot; uploads go on
        meanwhile) in a temporary file next to the database, deleted after the transfer. The
        copy is taken once the response has started, so a failure ends the transfer early
        (`lifemap backup` checks the file it saved with `PRAGMA integrity_check`).
        `lifemap restore` (on the server's host, server stopped) refuses a file whose
        integrity check fails (`backup_corrupt`), that is missing (`backup_missing`), is not a
        lifemap database (`backup_not_lifemap`) or has migrations this binary does not know
        (`backup_too_new`), and a target database still open elsewhere (`database_in_use`).
      responses:
        '408':
          $ref: '#/components/responses/BodyTimeout'
        '200':
          description: The database file, streamed.
          content:
            application/vnd.sqlite3:
              schema:
                type: string
                format: binary
        '409':
          description: |
            `backup_unsupported`: the server stores its maps in PostgreSQL; back that up with
            PostgreSQL's own tools (`pg_dump`, or the cluster's continuous backups).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '503':
          description: |
            `export_busy` (with `Retry-After`): two exports or backups are already streaming
            (each holds a database read connection while its client reads).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '403':
          $ref: '#/components/responses/Forbidden'
        '429':
          $ref: '#/components/responses/RateLimited'
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
      description: |
        An access token (`lm_…`, from `POST /v1/tokens` or `lifemap token create`) or the
        server's `LIFEMAP_ADMIN_TOKEN`, as `Authorization: Bearer <token>`.
  parameters:
    Token:
      name: token
      in: path
      required: true
      description: A token id, as returned in `Token.id`. An id that does not exist is `404 token_not_found`.
      schema:
        type: string
        pattern: '^(0|[1-9][0-9]*)$'
      example: '1'
    Map:
      name: map
      in: path
      required: true
      description: A map id, as returned in `Map.id`. An id that does not exist is `404 map_not_found`.
      schema:
        type: string
        pattern: '^(0|[1-9][0-9]*)$'
      example: '1'
    Session:
      name: session
      in: path
      required: true
      description: A session id of the map, as returned in `Session.id`. An id that does not exist is `404 session_not_found`.
      schema:
        type: string
        pattern: '^(0|[1-9][0-9]*)$'
      example: '1'
    Keyframe:
      name: keyframe
      in: path
      required: true
      description: A keyframe id of the map, as returned in `BatchResult.accepted`. An id that does not exist is `404 keyframe_not_found`.
      schema:
        type: string
        pattern: '^(0|[1-9][0-9]*)$'
      example: '1'
    Job:
      name: job
      in: path
      required: true
      description: A job id, as returned in `JobAccepted.job`, of the form `<map>-<n>` (the map id, a hyphen, the job's number within the map). An id that does not exist is `404 job_not_found`.
      schema:
        type: string
        pattern: '^(0|[1-9][0-9]*)-(0|[1-9][0-9]*)$'
      example: '1-3'
  responses:
    BodyTimeout:
      description: '`body_timeout`: the request body stalled longer than the body timeout (10 s by default); nothing was stored.'
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    Unauthorized:
      description: '`unauthorized`: no token, or a token that is unknown, expired or revoked.'
      headers:
        WWW-Authenticate:
          description: '`Bearer`.'
          schema:
            type: string
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    Forbidden:
      description: |
        `forbidden`: a valid token without the right (its role, or a map outside its scope).
        A token that may not see a map gets this answer for it whether or not the map exists.
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    RateLimited:
      description: '`rate_limited`: this token sent more than its rate allows; retry after `Retry-After` seconds.'
      headers:
        Retry-After:
          description: Whole seconds to wait (at least 1).
          schema:
            type: integer
            minimum: 1
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    Unavailable:
      description: |
        `overloaded` (relocalize only: the relocalization queue is full, or no slot freed
        within the queue wait), `timeout` (not answered within the operation's time limit) or
        `storage_unavailable` (a shared PostgreSQL store cannot be reached for a moment: a
        restart or failover). Retry after the `Retry-After` seconds; nothing half-done is stored.
      headers:
        Retry-After:
          description: Seconds to wait before retrying.
          schema:
            type: integer
            minimum: 0
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    Internal:
      description: '`internal`: an unexpected server or storage failure; nothing was changed.'
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    StorageFull:
      description: '`storage_full`: the database cannot grow (disk full, or its `--db-max-bytes` cap); nothing was stored. Reads are still served; writes commit again once space returns (the server probes for it every second and `/readyz` stops saying `degraded`).'
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    UnavailableOrReadOnly:
      description: |
        `timeout` (not answered within the operation's time limit) or `storage_read_only` (the
        database, its file system or its connection refuses writes). Nothing half-done is
        stored; retry after the `Retry-After` seconds.
      headers:
        Retry-After:
          description: Seconds to wait before retrying.
          schema:
            type: integer
            minimum: 0
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    StorageReadOnly:
      description: '`storage_read_only`: the database, its file system or its connection refuses writes; nothing was stored. Reads are still served. `Retry-After` says when to try again.'
      headers:
        Retry-After:
          description: Seconds to wait before retrying.
          schema:
            type: integer
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    MapNotFound:
      description: '`map_not_found`: no map has this id.'
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    MapOrVocabularyNotFound:
      description: '`map_not_found` (no such map), `vocabulary_not_found` (the map has no active vocabulary yet: none was trained or imported, or the first job has not finished).'
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
    MapOrSessionNotFound:
      description: '`map_not_found` (no such map), `session_not_found` (the map has no such session).'
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
  schemas:
    Rate:
      type: object
      required: [attempts, localized, success_rate]
      properties:
        attempts:
          type: integer
          minimum: 0
        localized:
          type: integer
          minimum: 0
        success_rate:
          description: '`localized / attempts`; null without attempts.'
          type: [number, 'null']
    Fleet:
      type: object
      required: [at, maps]
      properties:
        at:
          description: Unix seconds the figures were read at.
          type: number
        maps:
          type: array
          items:
            type: object
            required: [map, name, sessions, keyframes, places, experiences, keyframe_bytes, last_upload, relocalization_hour, relocalization_day]
            properties:
              map:
                type: string
              name:
                type: string
              sessions:
                type: integer
              keyframes:
                type: integer
              places:
                type: integer
              experiences:
                type: integer
              keyframe_bytes:
                type: integer
              last_upload:
                description: Unix seconds of the last upload batch; null before the first.
                type: [number, 'null']
              relocalization_hour:
                $ref: '#/components/schemas/Rate'
              relocalization_day:
                $ref: '#/components/schemas/Rate'
    MapDashboard:
      type: object
      required: [map, at, floor_plan, growth, relocalization, jobs]
      properties:
        map:
          type: string
        at:
          type: number
        floor_plan:
          type: object
          required: [keyframes, in_map_frame, shown, stride, bounds, sessions]
          properties:
            keyframes:
              type: integer
            in_map_frame:
              description: Keyframes of sessions in the map frame (the others have no map position yet).
              type: integer
            shown:
              type: integer
            stride:
              type: integer
              minimum: 1
            bounds:
              description: '`[x_min, y_min, x_max, y_max]` of the drawn points, metres; null when none.'
              type: [array, 'null']
              items:
                type: number
            sessions:
              type: array
              items:
                type: object
                required: [session, robot, label, state, in_map_frame, keyframes, distance_m, points, experiences]
                properties:
                  session:
                    type: string
                  robot:
                    type: string
                  label:
                    type: [string, 'null']
                  state:
                    type: string
                  in_map_frame:
                    type: boolean
                  keyframes:
                    type: integer
                  distance_m:
                    type: number
                  points:
                    type: array
                    items:
                      type: array
                      items:
                        type: number
                  experiences:
                    type: array
                    items:
                      type: [integer, 'null']
        growth:
          type: array
          items:
            type: object
            required: [session, samples]
            properties:
              session:
                type: string
              samples:
                description: '`[distance_m, keyframes]` after upload batches (at most 200, the last kept).'
                type: array
                items:
                  type: array
                  items:
                    type: number
        relocalization:
          type: array
          items:
            type: object
            required: [start, attempts, by_status, p50_ms, p95_ms, p99_ms]
            properties:
              start:
                type: number
              attempts:
                type: integer
              by_status:
                type: object
                additionalProperties:
                  type: integer
              p50_ms:
                type: [number, 'null']
              p95_ms:
                type: [number, 'null']
              p99_ms:
                type: [number, 'null']
        jobs:
          type: array
          items:
            type: object
            required: [job, kind, state, progress, created_at, updated_at]
            properties:
              job:
                type: string
              kind:
                type: string
              state:
                type: string
                enum: [queued, running, done, failed]
              progress:
                type: number
              created_at:
                type: number
              updated_at:
                type: number
    Role:
      type: string
      enum: [robot, operator, viewer, admin]
    Scope:
      description: '`"*"` (every map) or a list of map ids.'
      oneOf:
        - type: string
          const: '*'
        - type: array
          minItems: 1
          items:
            type: string
            pattern: '^(0|[1-9][0-9]*)$'
    CreateToken:
      type: object
      required: [role, maps, name]
      additionalProperties: false
      properties:
        role:
          $ref: '#/components/schemas/Role'
        maps:
          $ref: '#/components/schemas/Scope'
        name:
          $ref: '#/components/schemas/Name'
        expires_at:
          description: Unix seconds; absent or null for no expiry.
          type: [number, 'null']
    CreatedToken:
      type: object
      required: [id, token, role, maps, name, expires_at, created_at]
      properties:
        id:
          type: string
        token:
          description: The secret, shown only in this answer.
          type: string
        role:
          $ref: '#/components/schemas/Role'
        maps:
          $ref: '#/components/schemas/Scope'
        name:
          type: string
        expires_at:
          type: [number, 'null']
        created_at:
          type: number
    Token:
      type: object
      required: [id, name, role, maps, created_at, expires_at, revoked_at, state]
      properties:
        id:
          type: string
        name:
          type: string
        role:
          $ref: '#/components/schemas/Role'
        maps:
          $ref: '#/components/schemas/Scope'
        created_at:
          type: number
        expires_at:
          type: [number, 'null']
        revoked_at:
          type: [number, 'null']
        state:
          type: string
          enum: [active, expired, revoked]
    TokenList:
      type: object
      required: [tokens]
      properties:
        tokens:
          type: array
          items:
            $ref: '#/components/schemas/Token'
    AuditEntry:
      type: object
      required: [id, at, token, token_name, role, method, route, map, request_id, status]
      properties:
        id:
          type: string
        at:
          description: Unix seconds.
          type: number
        token:
          description: The token's id; null for the server's `LIFEMAP_ADMIN_TOKEN` (and `lifemap token` commands).
          type: [string, 'null']
        token_name:
          type: string
        role:
          $ref: '#/components/schemas/Role'
        method:
          type: string
        route:
          description: The route template, e.g. `/v1/maps/{map}`.
          type: string
        map:
          type: [string, 'null']
        request_id:
          description: The request's `x-request-id`.
          type: [string, 'null']
        status:
          description: The HTTP status of the answer.
          type: integer
    AuditPage:
      type: object
      required: [entries, next_before]
      properties:
        entries:
          type: array
          items:
            $ref: '#/components/schemas/AuditEntry'
        next_before:
          description: The `before` of the next (older) page; null on the last page.
          type: [string, 'null']
    Error:
      description: |
        Every 4xx/5xx answer. `code` is stable and machine-readable; `message` is for humans
        and may change. Codes not tied to one operation: `route_not_found` (404, no such path),
        `method_not_allowed` (405, the path does not take that method), `body_timeout` (408,
        the body stalled), `timeout` (503 with `Retry-After`, the operation's time limit
        passed), `internal` (500), and on any write `storage_read_only` (503, with
        `Retry-After`) and `storage_full` (507).
      type: object
      required: [error]
      properties:
        error:
          type: object
          required: [code, message]
          properties:
            code:
              type: string
              pattern: '^[a-z][a-z0-9_]*$'
              examples: [map_not_found]
            message:
              type: string
              minLength: 1
              examples: [map not found]
    Position:
      description: '`[x, y, z]` in metres.'
      type: array
      items:
        type: number
      minItems: 3
      maxItems: 3
    Quaternion:
      description: '`[qx, qy, qz, qw]` (ROS order), a unit quaternion (norm within 1e-3 of 1 is normalised; otherwise `422 invalid_quaternion`).'
      type: array
      items:
        type: number
      minItems: 4
      maxItems: 4
    Pose:
      description: 'A rigid transform; for keyframes T_frame←camera (camera-to-world, as the TUM RGB-D ground truth).'
      type: object
      required: [position, orientation]
      properties:
        position:
          $ref: '#/components/schemas/Position'
        orientation:
          $ref: '#/components/schemas/Quaternion'
    Covariance:
      description: |
        36 numbers, row-major 6×6, order (x, y, z, rx, ry, rz); the rotation part is a tangent
        vector applied on the left: T_true = Exp(δ) · T_est. (For relocalization; no current
        operation uses it.)
      type: array
      items:
        type: number
      minItems: 36
      maxItems: 36
    Camera:
      description: |
        Pinhole intrinsics in raw pixels, OpenCV camera frame (x right, y down, z forward).
        `fx`, `fy` must be positive and `width`, `height` non-zero (else `422 invalid_camera`).
        In responses `distortion` is always present (`null` when there is none).
      type: object
      required: [fx, fy, cx, cy, width, height]
      properties:
        fx:
          type: number
          exclusiveMinimum: 0
        fy:
          type: number
          exclusiveMinimum: 0
        cx:
          type: number
        cy:
          type: number
        width:
          type: integer
          minimum: 1
          maximum: 4294967295
        height:
          type: integer
          minimum: 1
          maximum: 4294967295
        distortion:
          description: '`[k1, k2, p1, p2, k3]` (OpenCV radial-tangential), or null for none.'
          type: [array, 'null']
          items:
            type: number
          minItems: 5
          maxItems: 5
    Keypoint:
      description: |
        `[x, y, octave, angle_deg]`: raw pixel position (pixel (0,0) is the centre of the
        top-left pixel; inside [-0.5, width-0.5) × [-0.5, height-0.5)), pyramid octave (an
        integer 0–255) and orientation in degrees within [0, 360], or −1 when unknown. Stored
        as 32-bit floats, so read-back values are rounded to f32.
      type: array
      items:
        type: number
      minItems: 4
      maxItems: 4
    Descriptors:
      description: Standard base64 (with padding) of n × 32 bytes, one 256-bit ORB/BRIEF descriptor per keypoint, in keypoint order.
      type: string
      contentEncoding: base64
    FrameId:
      description: |
        A client's id of a camera frame (e.g. `cam0/1717171717.250`): 1–128 characters, none of
        the characters a `Name` may not contain (controls, bidirectional and zero-width ones).
      type: string
      minLength: 1
      maxLength: 128
      pattern: '^[^\u0000-\u001f\u007f-\u009f\u00ad\u061c\u180e\u200b-\u200f\u2028-\u202e\u2060-\u2064\u2066-\u206f\ufeff\ufff9-\ufffb]+$'
      examples: [cam0/17]
    Name:
      description: |
        A map name, robot or label: 1–200 characters with at least one that is not white
        space, and none of U+0000–U+001F, U+007F–U+009F (controls, newlines included), U+00AD,
        U+061C, U+180E, U+200B–U+200F, U+2028–U+202E, U+2060–U+2064, U+2066–U+206F, U+FEFF,
        U+FFF9–U+FFFB (line separators, bidirectional embeddings, overrides, isolates and
        marks, zero-width spaces and joiners, invisible operators): they hide or reorder what
        an operator reads.
      type: string
      minLength: 1
      maxLength: 200
      pattern: '^[^\u0000-\u001f\u007f-\u009f\u00ad\u061c\u180e\u200b-\u200f\u2028-\u202e\u2060-\u2064\u2066-\u206f\ufeff\ufff9-\ufffb]*[^\s\u0000-\u001f\u007f-\u009f\u00ad\u061c\u180e\u200b-\u200f\u2028-\u202e\u2060-\u2064\u2066-\u206f\ufeff\ufff9-\ufffb][^\u0000-\u001f\u007f-\u009f\u00ad\u061c\u180e\u200b-\u200f\u2028-\u202e\u2060-\u2064\u2066-\u206f\ufeff\ufff9-\ufffb]*$'
      examples: [warehouse-a]
    CreateMap:
      type: object
      required: [name]
      properties:
        name:
          description: Unique among maps (see `Name`).
          $ref: '#/components/schemas/Name'
    Map:
      type: object
      required: [id, name, created_at]
      properties:
        id:
          type: string
        name:
          type: string
        created_at:
          description: Unix time in seconds.
          type: number
    MapList:
      type: object
      required: [maps]
      properties:
        maps:
          type: array
          items:
            $ref: '#/components/schemas/Map'
    MergeRequest:
      type: object
      required: [sessions]
      additionalProperties: false
      properties:
        sessions:
          description: Ids of the sessions to merge (1–64, distinct). Every session already in the map frame takes part as the target.
          type: array
          items:
            type: string
          minItems: 1
          maxItems: 64
          uniqueItems: true
        ground_truth:
          description: Optional true `T_map←camera` (any fixed frame) per keyframe, for the report's ATE.
          type: array
          items:
            type: object
            required: [session, client_id, pose]
            additionalProperties: false
            properties:
              session:
                type: string
              client_id:
                type: string
              pose:
                $ref: '#/components/schemas/Pose'
        dry_run:
          description: Plan only. The job searches closures, solves and reports (`dry_run` true in its report; `keyframes_moved` / `points_moved` are what a merge would move) but writes nothing.
          type: boolean
          default: false
      examples:
        - sessions: ['2']
    MapSettings:
      type: object
      description: Per-map lifelong settings; every field optional with the default shown; unknown fields are rejected.
      additionalProperties: false
      properties:
        cull:
          $ref: '#/components/schemas/CullPolicy'
        cull_on_upload:
          description: Cull the covisible neighbours of every uploaded batch (default true).
          type: boolean
        places:
          type: object
          description: 'A place is a floor cell of the map frame x a heading bin of the optical axis (default 2 m, 8 bins).'
          required: [cell_size, heading_bins]
          additionalProperties: false
          properties:
            cell_size:
              type: number
              exclusiveMinimum: 0
            heading_bins:
              type: integer
              minimum: 1
              maximum: 65535
        novelty:
          type: object
          additionalProperties: false
          properties:
            min_verified:
              description: Experiences that must verify a keyframe for it to be no novelty (default 1).
              type: integer
              minimum: 1
            keyframes_per_experience:
              description: Keyframes an experience keeps before verified revisits are dropped (default 4).
              type: integer
              minimum: 1
        novelty_gate:
          description: Run the experience novelty gate on uploads from sessions in the map frame (default true).
          type: boolean
        novelty_min_inlier_fraction:
          description: An experience verifies a keyframe when relocalization against it succeeds with at least this fraction of the keyframe's features as inliers (default 0.1).
          type: number
          minimum: 0
          maximum: 1
        max_experiences_per_place:
          description: Experiences a place may hold; at the cap an unverified keyframe is dropped as `saturated` (default 4; 0 = no limit).
          type: integer
          minimum: 0
        query_budget_seconds:
          description: S of the break-even size M = S / c_q (default 0.2).
          type: number
          exclusiveMinimum: 0
        region_size_m:
          description: Side of the floor-plan cells relocalization attempts are grouped by (default 5).
          type: number
          exclusiveMinimum: 0
    CullPolicy:
      type: object
      additionalProperties: false
      properties:
        redundancy_threshold:
          type: number
          exclusiveMinimum: 0
          maximum: 1
        min_other_observers:
          type: integer
          minimum: 1
        min_point_observers:
          description: Points with fewer observers after a removal are deleted (1; the SQLite store supports only 1).
          type: integer
          minimum: 1
          maximum: 1
        cull_unplaced:
          description: Whether keyframes without a place (session not in the map frame) may be culled (default false).
          type: boolean
    CullRequest:
      type: object
      additionalProperties: false
      properties:
        dry_run:
          type: boolean
        keyframes:
          description: Keyframe ids to check, in order (all keyframes of the map when absent or null).
          type: [array, 'null']
          items:
            type: string
        policy:
          description: Thresholds for this pass (the map's `cull` settings when absent or null).
          anyOf:
            - $ref: '#/components/schemas/CullPolicy'
            - type: 'null'
    CullReport:
      type: object
      required: [dry_run, checked, culled, points_deleted, observer_decrements, policy, keyframes]
      properties:
        dry_run:
          type: boolean
        checked:
          type: integer
        culled:
          type: array
          items:
            type: string
        points_deleted:
          type: integer
        observer_decrements:
          type: integer
        policy:
          $ref: '#/components/schemas/CullPolicy'
        keyframes:
          description: 'Per candidate checked: points, redundant points, redundancy, decision (remove | keep) and reason (redundant, not_redundant, no_map_points, last_witness, unplaced).'
          type: array
          items:
            type: object
    MapStats:
      type: object
      required: [map, sessions, keyframes, map_points, observations, posting_entries, bytes]
      properties:
        map:
          description: The map id as given in the path.
          type: string
        sessions:
          type: integer
          minimum: 0
        keyframes:
          description: Stored (not culled) keyframes.
          type: integer
          minimum: 0
        map_points:
          description: Map point rows, i.e. landmarks given by clients in `points`; points made from depth are stored with their keyframe and not counted.
          type: integer
          minimum: 0
        observations:
          description: (keyframe, map point) observation pairs, i.e. the sum of `StoredPoint.observers` over the map's points (depth points not counted).
          type: integer
          minimum: 0
        posting_entries:
          description: Entries of the retrieval index (inverted file) under the active vocabulary; 0 while the map has none.
          type: integer
          minimum: 0
        bytes:
          type: object
          required: [keyframes]
          properties:
            keyframes:
              description: Bytes of stored keyframe data (keypoints, descriptors, observations, pose and camera; depth and bag-of-words vectors not counted).
              type: integer
              minimum: 0
            database_file:
              description: Size of the whole database file (all maps).
              type: integer
            index_memory:
              description: Heap bytes of the map's in-memory inverted index.
              type: integer
        places:
          description: Places (floor cell x heading bin) with at least one experience.
          type: integer
        experiences:
          type: integer
        experiences_per_place:
          description: 'Histogram: `buckets` of [experiences, places], `items`, `mean`, `max`.'
          type: object
        place_visits:
          description: Verified revisits recorded (keyframes the novelty gate did not store).
          type: integer
        posting_lengths:
          description: 'Histogram of posting-list lengths: log2 `buckets` ({lo, hi, count}), `lists`, `total`, `max`, `mean`.'
          type: object
        distance_m:
          description: Distance driven by every session of the map, from all uploaded poses.
          type: number
        keyframes_per_metre:
          type: number
        growth:
          description: 'Keyframes against distance driven: `samples` ({distance_m, keyframes}, one per upload batch, thinned to 200), `overall_per_metre`, `recent_per_metre` (last quarter of the distance; near 0 once the map is bounded).'
          type: [object, 'null']
        query_cost_per_keyframe_s:
          description: c_q, the least-squares slope through the origin of relocalization latency against map size over the latest attempts; null before any attempt.
          type: [number, 'null']
        break_even:
          description: '`budget_seconds` S (settings), `cost_per_keyframe_seconds` c_q and `keyframes` M = S / c_q; null before any attempt.'
          type: [object, 'null']
        relocalization:
          description: 'From the attempt log: `attempts`, `localized`, `success_rate`, `by_status`, and `regions` (per floor-plan cell of `region_size_m`: `cell`, `origin`, `attempts`, `localized`, `success_rate`, `success_rate_95` Wilson interval).'
          type: object
    SessionState:
      type: string
      enum: [open, closed, merged]
    CreateSession:
      type: object
      required: [robot]
      properties:
        robot:
          description: The robot's name (see `Name`).
          $ref: '#/components/schemas/Name'
        label:
          description: Optional (null or absent for none); when given, a `Name`.
          anyOf:
            - $ref: '#/components/schemas/Name'
            - type: 'null'
        in_map_frame:
          description: The robot uploads poses already in the map frame (it relocalized on boot); default false. The first session of a map is always in the map frame.
          type: boolean
    Session:
      type: object
      required: [id, map, robot, label, state, in_map_frame, map_from_session, keyframes, created_at]
      properties:
        id:
          type: string
        map:
          description: The id of the map the session belongs to.
          type: string
        robot:
          type: string
        label:
          type: [string, 'null']
        state:
          $ref: '#/components/schemas/SessionState'
        in_map_frame:
          description: Whether the session's frame is known in the map frame (`map_from_session` is then set).
          type: boolean
        map_from_session:
          description: T_map←session when `in_map_frame`, else null.
          anyOf:
            - $ref: '#/components/schemas/Pose'
            - type: 'null'
        keyframes:
          description: Stored (not culled) keyframes of the session.
          type: integer
          minimum: 0
        created_at:
          description: Unix time in seconds.
          type: number
    SessionList:
      type: object
      required: [sessions]
      properties:
        sessions:
          type: array
          items:
            $ref: '#/components/schemas/Session'
    KeyframeUpload:
      type: object
      required: [client_id, timestamp, pose, camera, keypoints, descriptors]
      properties:
        client_id:
          description: Chosen by the client, unique within the session; 1–128 bytes. Re-sending it is a no-op.
          type: string
          minLength: 1
          examples: [kf-000123]
        timestamp:
          description: Seconds (e.g. Unix time, as in TUM RGB-D).
          type: number
        pose:
          description: T_session←camera.
          $ref: '#/components/schemas/Pose'
        camera:
          $ref: '#/components/schemas/Camera'
        keypoints:
          type: array
          items:
            $ref: '#/components/schemas/Keypoint'
          maxItems: 10000
        descriptors:
          $ref: '#/components/schemas/Descriptors'
        landmarks:
          description: Optional; per keypoint the session-local id of the 3-D point it observes, or null.
          type: [array, 'null']
          items:
            type: [integer, 'null']
            minimum: 0
            maximum: 9223372036854775807
        depth:
          description: Optional (RGB-D); per keypoint the depth along the camera z axis in metres (positive), or null.
          type: [array, 'null']
          items:
            type: [number, 'null']
            exclusiveMinimum: 0
    Point:
      description: A landmark position in the session frame (a later batch may update it).
      type: object
      required: [id, position]
      properties:
        id:
          description: The session-local landmark id that `landmarks` refers to.
          type: integer
          minimum: 0
          maximum: 9223372036854775807
        position:
          $ref: '#/components/schemas/Position'
    KeyframeBatch:
      type: object
      required: [keyframes]
      properties:
        keyframes:
          description: At most the server's `max_batch` (1000 by default); `client_id`s distinct.
          type: array
          items:
            $ref: '#/components/schemas/KeyframeUpload'
        points:
          description: Optional (defaults to empty); ids distinct.
          type: array
          items:
            $ref: '#/components/schemas/Point'
      examples:
        - keyframes:
            - client_id: kf-000123
              timestamp: 1305031102.175304
              pose:
                position: [0, 0, 0]
                orientation: [0, 0, 0, 1]
              camera:
                fx: 517.3
                fy: 516.5
                cx: 318.6
                cy: 255.3
                width: 640
                height: 480
              keypoints:
                - [320.5, 240.0, 0, 87.2]
              descriptors: /Ly88qltVY+7v6QZ3v9IG4HX7RA6b9sz29NVf8BwhiI=
              landmarks: [17]
          points:
            - id: 17
              position: [1.0, 0.2, 3.1]
    BatchResult:
      type: object
      required: [accepted, duplicates, culled, novel_experiences]
      properties:
        accepted:
          description: Ids of the newly stored keyframes, in batch order (duplicates left out).
          type: array
          items:
            type: string
        duplicates:
          description: '`client_id`s the session had already stored (not stored again).'
          type: array
          items:
            type: string
        culled:
          description: Ids of stored keyframes culled (no longer stored) because of this batch.
          type: array
          items:
            type: string
        novel_experiences:
          description: How many of the accepted keyframes started a new experience of their place.
          type: integer
          minimum: 0
        revisits:
          description: '`client_id`s the novelty gate dropped as verified revisits of a known experience (a visit is recorded, nothing else stored).'
          type: array
          items:
            type: string
        saturated:
          description: '`client_id`s the novelty gate dropped because no experience verified them and their place already holds `max_experiences_per_place` experiences.'
          type: array
          items:
            type: string
    StoredPoint:
      type: object
      required: [id, local_id, position, observers]
      properties:
        id:
          description: The server's map point id (what `Keyframe.landmarks` refers to).
          type: integer
          minimum: 0
          maximum: 4294967295
        local_id:
          description: The client's session-local landmark id (today always set, since points made from depth are not map points; null is reserved for points the server makes itself).
          type: [integer, 'null']
          minimum: 0
        position:
          description: In the frame of the keyframe's session.
          $ref: '#/components/schemas/Position'
        observers:
          description: Keyframes observing the point.
          type: integer
          minimum: 0
          maximum: 4294967295
    Keyframe:
      type: object
      required: [id, session, client_id, timestamp, pose, map_pose, camera, keypoints, descriptors, landmarks, depth, points]
      properties:
        id:
          type: string
        session:
          description: The id of the keyframe's session.
          type: string
        client_id:
          type: string
        timestamp:
          type: number
        pose:
          description: T_session←camera.
          $ref: '#/components/schemas/Pose'
        map_pose:
          description: T_map←camera when the session is in the map frame, else null.
          anyOf:
            - $ref: '#/components/schemas/Pose'
            - type: 'null'
        camera:
          $ref: '#/components/schemas/Camera'
        keypoints:
          type: array
          items:
            $ref: '#/components/schemas/Keypoint'
        descriptors:
          $ref: '#/components/schemas/Descriptors'
        landmarks:
          description: Per keypoint the server's map point id it observes (see `points`), or null.
          type: array
          items:
            type: [integer, 'null']
            minimum: 0
            maximum: 4294967295
        depth:
          description: |
            Per keypoint the depth (metres along the camera z axis) its 3-D point was made from,
            as uploaded but rounded to a 32-bit float, or null; the whole field is null when no
            keypoint has a depth point. A keypoint that observes a landmark has a null depth here
            (the landmark takes precedence). Depth points are stored relative to the keyframe,
            not as map point rows: the point is `pose · back_project(keypoint, depth)` in the
            session frame and has no id in `landmarks` or `points`.
          type: [array, 'null']
          items:
            type: [number, 'null']
            exclusiveMinimum: 0
        points:
          description: The distinct map points this keyframe observes, by id (depth points are not among them).
          type: array
          items:
            $ref: '#/components/schemas/StoredPoint'
    TrajectoryPose:
      type: object
      required: [keyframe, timestamp, pose]
      properties:
        keyframe:
          description: The keyframe id.
          type: string
        timestamp:
          type: number
        pose:
          description: T_map←camera (T_session←camera while the session is not in the map frame).
          $ref: '#/components/schemas/Pose'
    Trajectory:
      type: object
      required: [session, in_map_frame, poses]
      properties:
        session:
          type: string
        in_map_frame:
          description: Whether `poses` are in the map frame (else in the session frame).
          type: boolean
        poses:
          description: Ordered by timestamp.
          type: array
          items:
            $ref: '#/components/schemas/TrajectoryPose'
    VocabularySource:
      description: '`trained` (on the map''s own descriptors), `imported` (a DBoW2 text vocabulary) or `generic` (the vocabulary lifemap ships, k = 10, L = 4, trained on public indoor images: a new map''s vocabulary until it has its own).'
      type: string
      enum: [trained, imported, generic]
    Vocabulary:
      type: object
      required: [id, k, levels, words, source, created_at, indexed_keyframes]
      properties:
        id:
          description: The vocabulary id (changes with every training or import).
          type: string
        k:
          description: Branching factor of the tree.
          type: integer
          minimum: 2
          maximum: 255
        levels:
          description: Depth L of the tree.
          type: integer
          minimum: 1
          maximum: 16
        words:
          description: Leaves of the tree (at most k^L).
          type: integer
          minimum: 1
        source:
          $ref: '#/components/schemas/VocabularySource'
        created_at:
          description: Unix time in seconds.
          type: number
        indexed_keyframes:
          description: Keyframes in the in-memory inverted index that retrieval searches.
          type: integer
          minimum: 0
    TrainVocabulary:
      type: object
      properties:
        k:
          description: Branching factor; 10 when omitted or null.
          type: [integer, 'null']
          minimum: 2
          maximum: 64
          default: 10
        levels:
          description: Tree depth; when omitted or null, the deepest L ≤ 6 with k^L ≤ descriptors / 5 (at least 2).
          type: [integer, 'null']
          minimum: 1
          maximum: 8
      examples:
        - k: 10
          levels: 6
    JobAccepted:
      type: object
      required: [job]
      properties:
        job:
          description: The job id, for `GET /v1/jobs/{job}`.
          type: string
          examples: ['1-3']
    JobState:
      description: '`queued` (waiting for the one job slot), `running`, `done` (`report` holds the result) or `failed` (`report.error` says why).'
      type: string
      enum: [queued, running, done, failed]
    Job:
      type: object
      required: [id, map, kind, state, progress, report, created_at, updated_at]
      properties:
        id:
          description: '`<map>-<n>`, as in the path.'
          type: string
        map:
          description: The id of the job's map.
          type: string
        kind:
          description: What the job does; today `vocabulary_train` or `vocabulary_import` (more kinds may be added).
          type: string
          examples: [vocabulary_train]
        state:
          $ref: '#/components/schemas/JobState'
        progress:
          description: Fraction done in [0, 1]; 1 when `done`, 0 when `failed`.
          type: number
          minimum: 0
          maximum: 1
        report:
          description: |
            Null until the job ends, except a `vocabulary_train` or `merge` job's, which
            holds its request while queued or running (`{"request": {"k", "levels"}}` or
            `{"request": {"sessions", "dry_run"}}`, plus `"requeued"` when a restart, or
            another node taking over a dead node's jobs, queued it again; a merge is applied
            once: its write-back ends the job in the same transaction). A failed job: `{"error": "human text", "code": …}`,
            `code` one of `map_not_ready` (the map lacks what the job needs: a vocabulary,
            enough descriptors, keyframes), `storage_error`, `index_error`,
            `training_failed`, `merge_failed`, `internal_error` or `interrupted` (a restart
            stopped it; `error` says what to do; a map's first training is queued again
            instead, under the same id). A done
            `vocabulary_train` job: `{"vocabulary", "k", "levels", "words",
            "training_descriptors", "train_seconds", "keyframes_indexed"}`; a done
            `vocabulary_import` job: `{"vocabulary", "words", "keyframes_indexed"}`
            (`vocabulary` is the new vocabulary's id).
          type: [object, 'null']
        created_at:
          description: Unix time in seconds.
          type: number
        updated_at:
          description: Unix time in seconds of the last state or progress change.
          type: number
    RelocalizeRequest:
      type: object
      required: [camera, keypoints, descriptors]
      properties:
        camera:
          $ref: '#/components/schemas/Camera'
        keypoints:
          type: array
          items:
            $ref: '#/components/schemas/Keypoint'
          maxItems: 10000
        descriptors:
          $ref: '#/components/schemas/Descriptors'
        prior:
          description: The robot's prior pose T_map←camera with its 6×6 covariance.
          type: [object, 'null']
          required: [pose, covariance]
          properties:
            pose:
              $ref: '#/components/schemas/Pose'
            covariance:
              $ref: '#/components/schemas/Covariance'
        session:
          description: >-
            The asking robot's session id, recorded with the attempt. A session that is not yet
            in the map frame and has no keyframes is anchored by its first `localized` answer:
            the session frame is taken to be the camera at that query (the robot relocalizes on
            boot, before it uploads), so `T_map←session` = the returned pose and its uploads are
            in the map frame from then on. The `reason` then ends with "session anchored in the
            map frame by this fix".
          type: [string, 'null']
        timestamp:
          description: The frame's time (seconds, the client's clock), echoed in the answer.
          type: [number, 'null']
        frame_id:
          description: The client's id of the frame, echoed in the answer.
          oneOf:
            - $ref: '#/components/schemas/FrameId'
            - type: 'null'
      examples:
        - camera:
            fx: 517.3
            fy: 516.5
            cx: 318.6
            cy: 255.3
            width: 640
            height: 480
          keypoints:
            - [320.5, 240.0, 0, 87.2]
          descriptors: /Ly88qltVY+7v6QZ3v9IG4HX7RA6b9sz29NVf8BwhiI=
          session: '1'
    RelocalizeResponse:
      type: object
      required: [status, reason, pose, covariance, keyframe, inliers, correspondences, inlier_threshold, false_accept_probability, retrieval, ransac, timings_us]
      properties:
        status:
          type: string
          enum: [localized, not_localized, ambiguous, rejected_by_prior]
        reason:
          type: string
        pose:
          description: T_map←camera, only when `localized`.
          anyOf:
            - $ref: '#/components/schemas/Pose'
            - type: 'null'
        covariance:
          anyOf:
            - $ref: '#/components/schemas/Covariance'
            - type: 'null'
        keyframe:
          description: The keyframe of the matched place.
          type: [string, 'null']
        inliers:
          type: integer
        correspondences:
          type: integer
        inlier_threshold:
          description: Inlier threshold in pixels.
          type: number
        false_accept_probability:
          description: P(Binomial(n, p0) ≥ inliers), with the corrections documented in src/reloc.
          type: number
        retrieval:
          type: object
          properties:
            score:
              type: number
            margin:
              type: number
            candidates:
              description: Places verified geometrically.
              type: integer
            exhaustive:
              description: |
                `true` when the map had no vocabulary and at most the server's
                `--verify-all-max-keyframes` keyframes (0 by default: off), so every keyframe in the
                map frame was verified instead of retrieving candidates; `score` and `margin`
                are then 0.
              type: boolean
        ransac:
          type: object
          properties:
            iterations:
              type: integer
            budget:
              type: integer
        timings_us:
          type: object
          properties:
            bow:
              type: integer
            retrieve:
              type: integer
            match:
              type: integer
            ransac:
              type: integer
            refine:
              type: integer
            total:
              type: integer
            orb:
              description: Image requests only, decoding and ORB extraction.
              type: integer
        features:
          description: Image requests only, the keypoints the server extracted.
          type: integer
        timestamp:
          description: The request's `timestamp` (body field or image query parameter), only when given.
          type: number
        frame_id:
          description: The request's `frame_id` (body field or image query parameter), only when given.
          type: string
    RetrieveRequest:
      type: object
      required: [descriptors]
      properties:
        keypoints:
          description: Optional (defaults to empty). When given, only their number is used, to check that `descriptors` has one descriptor per keypoint.
          type: array
          items:
            $ref: '#/components/schemas/Keypoint'
        descriptors:
          $ref: '#/components/schemas/Descriptors'
        top:
          description: Most candidates (and places) to return; 10 when omitted or null.
          type: [integer, 'null']
          minimum: 1
          maximum: 1000
          default: 10
      examples:
        - descriptors: /Ly88qltVY+7v6QZ3v9IG4HX7RA6b9sz29NVf8BwhiI=
          top: 10
    Candidate:
      type: object
      required: [keyframe, score, common_words]
      properties:
        keyframe:
          description: The keyframe id.
          type: string
        score:
          description: DBoW2 L1 score of the keyframe's bag-of-words vector against the query's, in [0, 1] (1 = identical).
          type: number
          minimum: 0
          maximum: 1
        common_words:
          description: Words the keyframe shares with the query.
          type: integer
          minimum: 0
    Place:
      description: 'A covisibility group (ORB-SLAM relocalization candidates): a candidate keyframe with its covisible neighbours.'
      type: object
      required: [keyframe, score, group_score, group_size]
      properties:
        keyframe:
          description: The group's best-scoring keyframe.
          type: string
        score:
          description: That keyframe's score.
          type: number
          minimum: 0
        group_score:
          description: Scores accumulated over the keyframe and its scored covisible neighbours.
          type: number
          minimum: 0
        group_size:
          description: Keyframes in the group.
          type: integer
          minimum: 1
    RetrieveResponse:
      type: object
      required: [candidates, margin, achievable_score, places, postings_touched, timings_us]
      properties:
        candidates:
          description: Best first (ties by keyframe id), at most `top`; only keyframes scoring at least 1 % of `achievable_score`.
          type: array
          items:
            $ref: '#/components/schemas/Candidate'
        margin:
          description: Top-1 score minus top-2 score over every keyframe sharing a word with the query, before the minimum-score rule (top-2 counts as 0 when only one keyframe shares a word). A small margin means an ambiguous (perceptually aliased) place.
          type: number
          minimum: 0
        achievable_score:
          description: The best score any keyframe could reach for this query, given which of its words occur in the map at all; the scale of the minimum-score rule.
          type: number
          minimum: 0
        places:
          description: |
            Candidates grouped with their covisible neighbours, best group first, at most
            `top`, each keyframe in one group only (ORB-SLAM's relocalization grouping:
            candidates passing the minimum-score rule, each scored together with up to 10
            covisible neighbours; groups scoring at least 75 % of the best group are kept.
            Unlike ORB-SLAM, candidates are not pre-filtered to those sharing 80 % of the
            largest number of common words: that filter removes the right place's neighbours).
          type: array
          items:
            $ref: '#/components/schemas/Place'
        postings_touched:
          description: Inverted-file postings read (the query's cost).
          type: integer
          minimum: 0
        timings_us:
          description: Server time in microseconds.
          type: object
          required: [bow, retrieve, total]
          properties:
            bow:
              description: Decoding and the bag-of-words transform.
              type: integer
              minimum: 0
            retrieve:
              description: Scoring and grouping.
              type: integer
              minimum: 0
            total:
              type: integer
              minimum: 0
