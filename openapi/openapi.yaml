# lifemap HTTP API: the machine-readable contract. Hand-written; it must agree with
# ../shared/API.md, with `lifemap::api::ROUTES` and with the wire types in `src/api/dto.rs`.
# The server serves this file verbatim at GET /openapi.yaml.
#
# FORMATTING RULES (tests/openapi.rs parses this file without a YAML crate; keep them):
# - two-space indentation, no tabs, no flow-style maps in the `paths:` section;
# - under `paths:`, a line indented by exactly two spaces and starting with `/` is a path
#   (OpenAPI syntax, e.g. `/v1/maps/{map}:`), and nothing else is indented by exactly two spaces;
# - an operation is a line indented by exactly four spaces under its path: `get:`, `post:`,
#   `put:`, `delete:` (...); the only other four-space keys there are `parameters:`, `summary:`
#   and `description:`;
# - under `components:`, kinds (`schemas:`, `responses:`, `parameters:`) are indented by two
#   spaces and their entries by four; references are written `$ref: '#/components/<kind>/<Name>'`.
# - every error `code` the server can return (see src/api and src/store) is named in this file.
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
      `415 unsupported_media_type`.
    - Errors: HTTP 4xx/5xx with `{"error": {"code": "snake_case_code", "message": "human
      text"}}` (schema `Error`). A rejected request changes nothing that is stored. Besides the
      codes listed per operation, any path not listed here is answered `404 route_not_found`,
      a listed path with a method it does not take `405 method_not_allowed`, and an unexpected
      server failure `500 internal`.
    - Ids (`map`, `session`, `keyframe`, point ids) are strings chosen by the server (today
      decimal integers); a path id that cannot exist is simply not found (404). The exception
      is `client_id`, chosen by the client for idempotency.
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
  license:
    name: Apache-2.0
    identifier: Apache-2.0
tags:
  - name: service
    description: Health, readiness and this description.
  - name: maps
    description: Maps, their sessions and statistics.
  - name: keyframes
    description: Uploading and reading keyframes and trajectories.
paths:
  /healthz:
    get:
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
      operationId: readyz
      tags: [service]
      summary: Readiness probe
      description: Answers `ready` once the store answers a query.
      responses:
        '200':
          description: The store is reachable; the body is `ready`.
          content:
            text/plain:
              schema:
                type: string
                const: ready
        '500':
          $ref: '#/components/responses/Internal'
  /openapi.yaml:
    get:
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
            blank or longer than 200 bytes).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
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
            or `label` is blank or longer than 200 bytes).
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Error'
        '500':
          $ref: '#/components/responses/Internal'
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
        is in this batch's `points` or was given by an earlier batch of the session), else a
        point the server back-projects from `depth[i]`, else none (the keypoint is used for
        retrieval only).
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
            - `too_many_keypoints`: more than 100000 keypoints in one keyframe;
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
        '500':
          $ref: '#/components/responses/Internal'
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
components:
  parameters:
    Map:
      name: map
      in: path
      required: true
      description: A map id, as returned in `Map.id`. An id that does not exist is `404 map_not_found`.
      schema:
        type: string
      example: '1'
    Session:
      name: session
      in: path
      required: true
      description: A session id of the map, as returned in `Session.id`. An id that does not exist is `404 session_not_found`.
      schema:
        type: string
      example: '1'
    Keyframe:
      name: keyframe
      in: path
      required: true
      description: A keyframe id of the map, as returned in `BatchResult.accepted`. An id that does not exist is `404 keyframe_not_found`.
      schema:
        type: string
      example: '1'
  responses:
    Internal:
      description: '`internal`: an unexpected server or storage failure; nothing was changed.'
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
    MapOrSessionNotFound:
      description: '`map_not_found` (no such map), `session_not_found` (the map has no such session).'
      content:
        application/json:
          schema:
            $ref: '#/components/schemas/Error'
  schemas:
    Error:
      description: |
        Every 4xx/5xx answer. `code` is stable and machine-readable; `message` is for humans
        and may change. Codes not tied to one operation: `route_not_found` (404, no such path),
        `method_not_allowed` (405, the path does not take that method), `internal` (500).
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
    CreateMap:
      type: object
      required: [name]
      properties:
        name:
          description: Unique among maps; 1–200 bytes, not blank.
          type: string
          minLength: 1
          examples: [warehouse-a]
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
          type: integer
          minimum: 0
        observations:
          description: Keypoints that observe a map point, over all keyframes.
          type: integer
          minimum: 0
        posting_entries:
          description: Entries of the retrieval index (inverted file).
          type: integer
          minimum: 0
        bytes:
          type: object
          required: [keyframes]
          properties:
            keyframes:
              description: Bytes of stored keyframe data.
              type: integer
              minimum: 0
    SessionState:
      type: string
      enum: [open, closed, merged]
    CreateSession:
      type: object
      required: [robot]
      properties:
        robot:
          description: 1–200 bytes, not blank.
          type: string
          minLength: 1
          examples: [amr-17]
        label:
          description: Optional; when given 1–200 bytes, not blank.
          type: [string, 'null']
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
          maxItems: 100000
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
          description: The client's session-local landmark id, or null for points made from depth.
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
      required: [id, session, client_id, timestamp, pose, map_pose, camera, keypoints, descriptors, landmarks, points]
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
        points:
          description: The distinct map points this keyframe observes, by id.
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
