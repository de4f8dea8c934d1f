openapi: 3.1.0
info:
  title: l2rsi
  description: LiDAR place recognition against remote-sensing semantic maps (L2RSI).
  license:
    name: Apache-2.0
    identifier: Apache-2.0
  version: 0.1.0
paths:
  /livez:
    get:
      tags:
      - health
      operationId: livez
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Health'
  /readyz:
    get:
      tags:
      - health
      summary: Ready when the database answers; the model and maps were loaded at start-up.
      operationId: readyz
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Readiness'
        '503':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/maps:
    get:
      tags:
      - maps
      operationId: list_maps
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapList'
  /v1/maps/{map}:
    get:
      tags:
      - maps
      operationId: get_map
      parameters:
      - name: map
        in: path
        description: map name
        required: true
        schema:
          type: string
      responses:
        '200':
          description: ''
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MapInfo'
        '404':
          description: ''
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
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/LocalizeParams'
            example:
              image: (PNG file)
              query: '{"compass_deg": 90}'
        required: true
      responses:
        '200':
          description: 'top-N submaps; GeoJSON FeatureCollection with `Accept: application/geo+json`'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/LocalizeResult'
        '400':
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
components:
  schemas:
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
    Health:
      type: object
      required:
      - status
      properties:
        status:
          type: string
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
          type:
          - string
          - 'null'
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
          type:
          - string
          - 'null'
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
          minimum: 0
        pixel_m:
          type: number
          format: double
        source:
          type: string
        source_sha256:
          type: string
        width:
          type: integer
          format: int64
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
        embed_ms:
          type: number
          format: double
        refine_ms:
          type: number
          format: double
        search_ms:
          type: number
          format: double
tags:
- name: health
- name: maps
- name: localize
