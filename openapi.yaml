openapi: 3.1.0
info:
  title: MotionGlot Server
  description: 'Batched inference for MotionGlot: text to robot and human motion, goal-conditioned robot motion, situational Q&A with human motion, and motion captioning. Generation endpoints accept "stream": true for server-sent events (admitted, tokens, chunk, then done or error).'
  license:
    name: Apache-2.0
  version: 0.1.0
paths:
  /health/live:
    get:
      tags:
      - service
      summary: 'Liveness: the model thread is running (503 once it stopped: restart the process).'
      operationId: live
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HealthResponse'
        '503':
          description: The model thread stopped
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HealthResponse'
  /health/ready:
    get:
      tags:
      - service
      summary: |-
        Readiness: the model is loaded, the service is not draining and the queue is not full. No
        model work is done here.
      operationId: ready
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HealthResponse'
        '503':
          description: Draining, saturated or stopped
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HealthResponse'
  /metrics:
    get:
      tags:
      - service
      summary: Prometheus metrics.
      operationId: metrics
      responses:
        '200':
          description: Prometheus text format
          content:
            text/plain: {}
  /openapi.json:
    get:
      tags:
      - service
      summary: This API's OpenAPI document.
      operationId: openapi
      responses:
        '200':
          description: OpenAPI 3.1 document
          content:
            application/json: {}
  /v1/human/answer:
    post:
      tags:
      - human
      summary: A situational question answered with human motion.
      operationId: human_answer
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/HumanAnswerRequest'
        required: true
      responses:
        '200':
          description: Human motions answering the question, as joints (JSON), a BVH file (format bvh) or server-sent events (stream true)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HumanMotionResponse'
            application/x-bvh:
              schema:
                type: string
            text/event-stream:
              schema:
                $ref: '#/components/schemas/StreamEvent'
        '400':
          description: Malformed JSON
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: An API key is required (the server runs with keys) and was missing or not valid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: Not application/json
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: 'Invalid fields: empty or over-long text, non-finite numbers, wrong array shapes, unknown gait, goal outside the grid, n or lengths over the limits'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The queue is full
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: Not ready or draining
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '504':
          description: Queue wait or request deadline exceeded
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/human/caption:
    post:
      tags:
      - human
      summary: Human motion captioning.
      operationId: human_caption
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/HumanCaptionRequest'
        required: true
      responses:
        '200':
          description: Captions of the motion
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/CaptionResponse'
        '400':
          description: Malformed JSON
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: An API key is required (the server runs with keys) and was missing or not valid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: Not application/json
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: 'Invalid fields: empty or over-long text, non-finite numbers, wrong array shapes, unknown gait, goal outside the grid, n or lengths over the limits'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The queue is full
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: Not ready or draining
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '504':
          description: Queue wait or request deadline exceeded
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/human/motion:
    post:
      tags:
      - human
      summary: Text to human motion.
      operationId: human_motion
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/HumanMotionRequest'
        required: true
      responses:
        '200':
          description: Generated human motions as joints (JSON), a BVH file (format bvh) or server-sent events (stream true)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/HumanMotionResponse'
            application/x-bvh:
              schema:
                type: string
            text/event-stream:
              schema:
                $ref: '#/components/schemas/StreamEvent'
        '400':
          description: Malformed JSON
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: An API key is required (the server runs with keys) and was missing or not valid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: Not application/json
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: 'Invalid fields: empty or over-long text, non-finite numbers, wrong array shapes, unknown gait, goal outside the grid, n or lengths over the limits'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The queue is full
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: Not ready or draining
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '504':
          description: Queue wait or request deadline exceeded
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/models:
    get:
      tags:
      - service
      summary: The loaded model, its vocabulary and the service's limits.
      operationId: models
      responses:
        '200':
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ModelsResponse'
  /v1/robot/caption:
    post:
      tags:
      - robot
      summary: Robot motion captioning.
      operationId: robot_caption
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/RobotCaptionRequest'
        required: true
      responses:
        '200':
          description: Captions of the motion
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/CaptionResponse'
        '400':
          description: Malformed JSON
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: An API key is required (the server runs with keys) and was missing or not valid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: Not application/json
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: 'Invalid fields: empty or over-long text, non-finite numbers, wrong array shapes, unknown gait, goal outside the grid, n or lengths over the limits'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The queue is full
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: Not ready or draining
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '504':
          description: Queue wait or request deadline exceeded
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/robot/goal:
    post:
      tags:
      - robot
      summary: Goal-conditioned robot motion.
      operationId: robot_goal
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/RobotGoalRequest'
        required: true
      responses:
        '200':
          description: Robot motions towards the goal cell, with whether each ended in it; server-sent events when stream is true
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RobotMotionResponse'
            text/event-stream:
              schema:
                $ref: '#/components/schemas/StreamEvent'
        '400':
          description: Malformed JSON
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: An API key is required (the server runs with keys) and was missing or not valid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: Not application/json
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: 'Invalid fields: empty or over-long text, non-finite numbers, wrong array shapes, unknown gait, goal outside the grid, n or lengths over the limits'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The queue is full
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: Not ready or draining
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '504':
          description: Queue wait or request deadline exceeded
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
  /v1/robot/motion:
    post:
      tags:
      - robot
      summary: Text to robot motion.
      operationId: robot_motion
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/RobotMotionRequest'
        required: true
      responses:
        '200':
          description: Generated robot motions; server-sent events when stream is true
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/RobotMotionResponse'
            text/event-stream:
              schema:
                $ref: '#/components/schemas/StreamEvent'
        '400':
          description: Malformed JSON
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '401':
          description: An API key is required (the server runs with keys) and was missing or not valid
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '413':
          description: Request body too large
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '415':
          description: Not application/json
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '422':
          description: 'Invalid fields: empty or over-long text, non-finite numbers, wrong array shapes, unknown gait, goal outside the grid, n or lengths over the limits'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '429':
          description: The queue is full
          headers:
            Retry-After:
              schema:
                type: integer
                format: int32
                minimum: 0
              description: Seconds to wait before retrying
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '503':
          description: Not ready or draining
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
        '504':
          description: Queue wait or request deadline exceeded
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ErrorBody'
components:
  schemas:
    CaptionResponse:
      type: object
      required:
      - id
      - task
      - seed
      - input_tokens
      - samples
      - stats
      properties:
        id:
          type: integer
          format: int64
          minimum: 0
        task:
          type: string
        seed:
          type: integer
          format: int64
          minimum: 0
        input_tokens:
          type: array
          items:
            type: integer
            format: int32
            minimum: 0
          description: The motion codes the caption was generated from.
        samples:
          type: array
          items:
            $ref: '#/components/schemas/CaptionSample'
        stats:
          $ref: '#/components/schemas/RequestStats'
    CaptionSample:
      type: object
      required:
      - text
      - finish_reason
      properties:
        text:
          type: string
        finish_reason:
          $ref: '#/components/schemas/FinishReason'
    ErrorBody:
      type: object
      description: The body of every error response.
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
          description: |-
            Stable machine-readable code: malformed_json, payload_too_large, unsupported_media_type,
            invalid_request, not_found, unauthorized, overloaded, unavailable, timeout, internal.
        message:
          type: string
    FinishReason:
      type: string
      enum:
      - end_token
      - length
    Gait:
      type: string
      enum:
      - trot
      - gallop
    GenerationOptions:
      type: object
      description: Fields every generation request has.
      properties:
        n:
          type:
          - integer
          - 'null'
          description: |-
            Number of samples (decoded in one batch); default 1, at most GET /v1/models'
            `limits.max_samples`.
          maximum: 32
          minimum: 1
        seed:
          type:
          - integer
          - 'null'
          minimum: 0
          description: Random when absent; always echoed in the response. Same request + same seed = same result.
          maximum: 18446744073709551615
        max_tokens:
          type:
          - integer
          - 'null'
          description: |-
            Answer length limit in tokens; the default, and the cap of larger values, is the
            bundle's limit for the task.
          minimum: 1
        min_tokens:
          type:
          - integer
          - 'null'
          description: |-
            Content tokens before the answer may end (motions: 0.2 s each); values past the answer
            length limit end the answer at that limit.
          minimum: 0
        sampling:
          $ref: '#/components/schemas/Sampling'
        best_of:
          type:
          - integer
          - 'null'
          description: |-
            Text-to-robot and text-to-human requests without streaming: candidates drawn per
            sample, of which the one the model itself captions most likely back to the request's
            text is returned (at most GET /v1/models' `limits.max_samples`, like `n`; held to
            `max_samples` / `n`, see `stats.best_of`; usage counts every candidate). Default 1.
          maximum: 32
          minimum: 1
        split_clauses:
          type:
          - boolean
          - 'null'
          description: |-
            Text-to-robot and text-to-human requests: a text that chains clauses with sequence
            words ("walk forward, then turn left", "..., after that ...", "... before ...") is
            answered clause by clause, each from its own prompt, and the motions joined into one
            (see `stats.clauses`). Default: the model's `split_clauses` (GET /v1/models). Other
            tasks read their input whole and refuse `true`.
      additionalProperties: false
    GoalGridInfo:
      type: object
      required:
      - size_m
      - cell_m
      - cells
      - order
      - replan_tokens
      properties:
        size_m:
          type: number
          format: float
        cell_m:
          type: number
          format: float
        cells:
          type: integer
          format: int32
          minimum: 0
        order:
          type: string
          description: How cells are numbered.
        replan_tokens:
          type: integer
          description: |-
            Goal requests re-aim the model every this many motion tokens unless they say
            otherwise (0: open loop).
          minimum: 0
    GoalOutcome:
      type: object
      description: Where a goal-task sample ended relative to its goal cell.
      required:
      - cell
      - reached
      properties:
        cell:
          type: integer
          format: int32
          minimum: 0
        end_cell:
          type:
          - integer
          - 'null'
          format: int32
          description: 'The cell of the end position (None: outside the grid).'
          minimum: 0
        reached:
          type: boolean
    GoalPoint:
      type: object
      description: A goal position in metres in the start frame (x forward, y left).
      required:
      - x
      - y
      properties:
        x:
          type: number
          format: float
          description: Metres forward, inside the 14 m goal grid centred on the start.
          minimum: -7.0
          exclusiveMaximum: 7.0
        y:
          type: number
          format: float
          description: Metres to the left, inside the goal grid.
          minimum: -7.0
          exclusiveMaximum: 7.0
      additionalProperties: false
    GptInfo:
      type: object
      required:
      - n_layer
      - n_head
      - n_embd
      - n_positions
      properties:
        n_layer:
          type: integer
          minimum: 0
        n_head:
          type: integer
          minimum: 0
        n_embd:
          type: integer
          minimum: 0
        n_positions:
          type: integer
          minimum: 0
    HealthResponse:
      type: object
      required:
      - status
      - queued
      - active_requests
      - active_samples
      - max_queue
      - draining
      properties:
        status:
          type: string
        queued:
          type: integer
          minimum: 0
        active_requests:
          type: integer
          minimum: 0
        active_samples:
          type: integer
          minimum: 0
        max_queue:
          type: integer
          minimum: 0
        draining:
          type: boolean
    HumanAnswerRequest:
      type: object
      required:
      - question
      properties:
        question:
          type: string
          description: |-
            A situational question, e.g. "How would someone greet a friend across the street?" (not
            blank, at most 1000 characters; a question longer than the prompt budget is cut at a
            word boundary, see `stats.prompt_truncated`).
          maxLength: 1000
          minLength: 1
          pattern: \S
        include_features:
          type: boolean
        format:
          $ref: '#/components/schemas/HumanFormat'
        options:
          $ref: '#/components/schemas/GenerationOptions'
        stream:
          type: boolean
      additionalProperties: false
      allOf:
      - not:
          required:
          - format
          - stream
          properties:
            format:
              const: bvh
            stream:
              const: true
      - not:
          required:
          - options
          properties:
            options:
              required:
              - best_of
              properties:
                best_of:
                  type: integer
                  minimum: 2
      - not:
          required:
          - options
          properties:
            options:
              required:
              - split_clauses
              properties:
                split_clauses:
                  const: true
    HumanCaptionRequest:
      type: object
      properties:
        joints:
          type:
          - array
          - 'null'
          items:
            type: array
            items:
              type: array
              items:
                type: number
                format: float
                minimum: -1000.0
                maximum: 1000.0
              minItems: 3
              maxItems: 3
            minItems: 22
            maxItems: 22
          description: |-
            Joint positions [frames][22][3] (metres, Y up), at least 5 frames (features, one token
            per 4 of them, are taken between frames); give exactly one of joints, features, tokens.
          minItems: 5
          maxItems: 452
        features:
          type:
          - array
          - 'null'
          items:
            type: array
            items:
              type: number
              format: float
              minimum: -10000.0
              maximum: 10000.0
            minItems: 263
            maxItems: 263
          description: HumanML3D features [frames][263] (not normalised), at least 4 frames.
          minItems: 4
          maxItems: 451
        tokens:
          type:
          - array
          - 'null'
          items:
            type: integer
            format: int32
            minimum: 0
            maximum: 255
          description: Human motion codes (codebook indices, see GET /v1/models).
          minItems: 1
          maxItems: 112
        options:
          $ref: '#/components/schemas/GenerationOptions'
      additionalProperties: false
      oneOf:
      - required:
        - joints
        properties:
          joints:
            type: array
      - required:
        - features
        properties:
          features:
            type: array
      - required:
        - tokens
        properties:
          tokens:
            type: array
      allOf:
      - not:
          required:
          - options
          properties:
            options:
              required:
              - best_of
              properties:
                best_of:
                  type: integer
                  minimum: 2
      - not:
          required:
          - options
          properties:
            options:
              required:
              - split_clauses
              properties:
                split_clauses:
                  const: true
    HumanFormat:
      type: string
      enum:
      - json
      - bvh
    HumanMotionRequest:
      type: object
      required:
      - text
      properties:
        text:
          type: string
          description: |-
            A description of the motion, e.g. "a person waves with their right hand" (not blank, at
            most 1000 characters; a text longer than the prompt budget is cut at a word boundary,
            see `stats.prompt_truncated`).
          maxLength: 1000
          minLength: 1
          pattern: \S
        include_features:
          type: boolean
          description: Include the raw 263-d HumanML3D features of each frame.
        format:
          $ref: '#/components/schemas/HumanFormat'
        options:
          $ref: '#/components/schemas/GenerationOptions'
        stream:
          type: boolean
      additionalProperties: false
      allOf:
      - not:
          required:
          - format
          - stream
          properties:
            format:
              const: bvh
            stream:
              const: true
      - not:
          required:
          - options
          - stream
          properties:
            options:
              required:
              - best_of
              properties:
                best_of:
                  type: integer
                  minimum: 2
            stream:
              const: true
    HumanMotionResponse:
      type: object
      required:
      - id
      - task
      - seed
      - samples
      - stats
      properties:
        id:
          type: integer
          format: int64
          minimum: 0
        task:
          type: string
        seed:
          type: integer
          format: int64
          minimum: 0
        samples:
          type: array
          items:
            $ref: '#/components/schemas/HumanSample'
        stats:
          $ref: '#/components/schemas/RequestStats'
    HumanSample:
      type: object
      required:
      - tokens
      - finish_reason
      - fps
      - duration_s
      - joints
      properties:
        tokens:
          type: array
          items:
            type: integer
            format: int32
            minimum: 0
          description: Human motion codes (VQ-VAE codebook indices).
        finish_reason:
          $ref: '#/components/schemas/FinishReason'
        fps:
          type: number
          format: float
        duration_s:
          type: number
          format: float
        joints:
          type: array
          items:
            type: array
            items:
              type: array
              items:
                type: number
                format: float
          description: '[frames][22][3], metres, Y up.'
        features:
          type:
          - array
          - 'null'
          items:
            type: array
            items:
              type: number
              format: float
          description: Raw 263-d HumanML3D features per frame.
    Limits:
      type: object
      required:
      - max_samples
      - max_text_chars
      - max_prompt_tokens
      - max_human_tokens
      - max_robot_tokens
      - max_caption_tokens
      - max_batch_size
      - max_queue
      - max_body_bytes
      properties:
        max_samples:
          type: integer
          minimum: 0
        max_text_chars:
          type: integer
          minimum: 0
        max_prompt_tokens:
          type: integer
          minimum: 0
        max_human_tokens:
          type: integer
          minimum: 0
        max_robot_tokens:
          type: integer
          minimum: 0
        max_caption_tokens:
          type: integer
          minimum: 0
        max_batch_size:
          type: integer
          minimum: 0
        max_queue:
          type: integer
          minimum: 0
        max_body_bytes:
          type: integer
          minimum: 0
    ModelsResponse:
      type: object
      required:
      - name
      - description
      - text_vocabulary
      - vocab_size
      - tasks
      - gaits
      - fps
      - frames_per_token
      - limits
      - goal_grid
      - gpt
      - synonyms
      - known_words
      - split_clauses
      properties:
        name:
          type: string
        description:
          type: string
        text_vocabulary:
          type: string
        vocab_size:
          type: integer
          format: int32
          minimum: 0
        tasks:
          type: array
          items:
            type: string
        gaits:
          type: array
          items:
            type: string
        fps:
          type: number
          format: float
        frames_per_token:
          type: integer
          minimum: 0
        limits:
          $ref: '#/components/schemas/Limits'
        goal_grid:
          $ref: '#/components/schemas/GoalGridInfo'
        gpt:
          $ref: '#/components/schemas/GptInfo'
        synonyms:
          type: integer
          description: |-
            Words and phrases outside the model's training texts that text prompts replace with a
            synonym it read (the bundle's `synonyms.tsv`; responses list the replacements in
            `stats.replaced_words`).
          minimum: 0
        known_words:
          type: integer
          description: |-
            Words of the model's training texts (the bundle's `known_words.txt`); a word of a text
            prompt that is none of them, nor a form of one, and has no synonym is left out (0: no
            list, every word is read).
          minimum: 0
        split_clauses:
          type: boolean
          description: |-
            Text-to-robot and text-to-human texts that chain clauses are answered clause by clause
            unless a request's `options.split_clauses` says otherwise.
    Pose2:
      type: object
      description: |-
        A planar pose in the start frame (x forward, y left, metres). The heading is not wrapped:
        it is the total turn in radians (counter-clockwise positive), so two full turns read 4 pi.
      required:
      - x
      - y
      - heading
      properties:
        x:
          type: number
          format: float
        y:
          type: number
          format: float
        heading:
          type: number
          format: float
    ReplacedWord:
      type: object
      required:
      - word
      - read_as
      properties:
        word:
          type: string
          description: As written in the request.
        read_as:
          type: string
          description: |-
            What the model read instead; empty when the word was left out (one the model never
            read, with no synonym).
    RequestStats:
      type: object
      required:
      - prompt_tokens
      - prompt_truncated
      - replaced_words
      - best_of
      - clauses
      - generated_tokens
      - queue_ms
      - inference_ms
      - total_ms
      properties:
        prompt_tokens:
          type: integer
          minimum: 0
        prompt_truncated:
          type: boolean
          description: |-
            The text was cut to its longest prefix (at a word boundary) that fits the bundle's
            prompt budget (GET /v1/models' `limits.max_prompt_tokens`).
        replaced_words:
          type: array
          items:
            $ref: '#/components/schemas/ReplacedWord'
          description: |-
            Words of the text that the model never read in training, each replaced by a synonym
            that it did read (the bundle's `synonyms.tsv`) or, without one, left out (`read_as`
            empty; the bundle's `known_words.txt`), in the order they occur.
        best_of:
          type: integer
          description: |-
            Candidates drawn per returned sample (`options.best_of`, held to 32 / `n` and to the
            server's batch); the token counts include every candidate.
          minimum: 1
        clauses:
          type: array
          items:
            type: string
          description: |-
            The clauses a text-to-robot or text-to-human text was answered as, one after the other,
            each as the model read it (`options.split_clauses`); empty when it was read whole.
        generated_tokens:
          type: integer
          minimum: 0
        queue_ms:
          type: number
          format: double
        inference_ms:
          type: number
          format: double
        total_ms:
          type: number
          format: double
    RobotCaptionRequest:
      type: object
      properties:
        velocities:
          type:
          - array
          - 'null'
          items:
            type: array
            items:
              type: number
              format: float
              minimum: -100.0
              maximum: 100.0
            minItems: 3
            maxItems: 3
          description: |-
            Body velocities [frames][3] = (v_forward, v_left, yaw_rate) at 20 fps, at least 4 frames;
            or give tokens.
          minItems: 4
          maxItems: 451
        tokens:
          type:
          - array
          - 'null'
          items:
            type: integer
            format: int32
            minimum: 0
            maximum: 127
          description: Robot motion codes (codebook indices).
          minItems: 1
          maxItems: 112
        options:
          $ref: '#/components/schemas/GenerationOptions'
      additionalProperties: false
      oneOf:
      - required:
        - velocities
        properties:
          velocities:
            type: array
      - required:
        - tokens
        properties:
          tokens:
            type: array
      allOf:
      - not:
          required:
          - options
          properties:
            options:
              required:
              - best_of
              properties:
                best_of:
                  type: integer
                  minimum: 2
      - not:
          required:
          - options
          properties:
            options:
              required:
              - split_clauses
              properties:
                split_clauses:
                  const: true
    RobotGoalRequest:
      type: object
      properties:
        goal:
          oneOf:
          - $ref: '#/components/schemas/GoalPoint'
            description: The goal as a position; give this or `cell`.
          - type: 'null'
        cell:
          type:
          - integer
          - 'null'
          format: int32
          description: The goal as a grid cell (row * 28 + col; see GET /v1/models).
          maximum: 783
          minimum: 0
        replan_tokens:
          type:
          - integer
          - 'null'
          format: int32
          description: |-
            Look where the robot stands and re-aim the model at the goal every this many motion
            tokens (0.2 s each); 0 samples the whole path open loop, as the paper does. Default:
            `goal_grid.replan_tokens` of GET /v1/models.
          minimum: 0
          maximum: 100
        options:
          $ref: '#/components/schemas/GenerationOptions'
        stream:
          type: boolean
      additionalProperties: false
      oneOf:
      - required:
        - goal
        properties:
          goal:
            type: object
      - required:
        - cell
        properties:
          cell:
            type: integer
      allOf:
      - not:
          required:
          - options
          properties:
            options:
              required:
              - best_of
              properties:
                best_of:
                  type: integer
                  minimum: 2
      - not:
          required:
          - options
          properties:
            options:
              required:
              - split_clauses
              properties:
                split_clauses:
                  const: true
    RobotMotionRequest:
      type: object
      required:
      - text
      properties:
        text:
          type: string
          description: |-
            The command, e.g. "walk forward, then turn left" (not blank, at most 1000
            characters; a text longer than the prompt budget is cut at a word boundary, see
            `stats.prompt_truncated`).
          maxLength: 1000
          minLength: 1
          pattern: \S
        gait:
          type:
          - string
          - 'null'
          description: 'Force the gait: "trot" or "gallop" (otherwise the model picks it from the phrasing).'
          pattern: ^(trot|gallop)$
        options:
          $ref: '#/components/schemas/GenerationOptions'
        stream:
          type: boolean
          description: Send server-sent events as motion is decoded.
      additionalProperties: false
      not:
        required:
        - options
        - stream
        properties:
          options:
            required:
            - best_of
            properties:
              best_of:
                type: integer
                minimum: 2
          stream:
            const: true
    RobotMotionResponse:
      type: object
      required:
      - id
      - task
      - seed
      - samples
      - stats
      properties:
        id:
          type: integer
          format: int64
          minimum: 0
        task:
          type: string
        seed:
          type: integer
          format: int64
          minimum: 0
        samples:
          type: array
          items:
            $ref: '#/components/schemas/RobotSample'
        stats:
          $ref: '#/components/schemas/RequestStats'
    RobotSample:
      type: object
      required:
      - tokens
      - finish_reason
      - fps
      - duration_s
      - velocities
      - path
      - end_pose
      properties:
        gait:
          oneOf:
          - $ref: '#/components/schemas/Gait'
          - type: 'null'
        tokens:
          type: array
          items:
            type: integer
            format: int32
            minimum: 0
          description: Robot motion codes (VQ-VAE codebook indices).
        finish_reason:
          $ref: '#/components/schemas/FinishReason'
        fps:
          type: number
          format: float
        duration_s:
          type: number
          format: float
        velocities:
          type: array
          items:
            type: array
            items:
              type: number
              format: float
          description: Per frame (v_forward m/s, v_left m/s, yaw_rate rad/s) in the body frame.
        path:
          type: array
          items:
            type: array
            items:
              type: number
              format: float
          description: Per frame end, (x, y, heading) in the start frame (x forward, y left).
        end_pose:
          $ref: '#/components/schemas/Pose2'
        goal:
          oneOf:
          - $ref: '#/components/schemas/GoalOutcome'
            description: Goal requests only.
          - type: 'null'
    Sampling:
      type: object
      description: 'How tokens are drawn. Defaults: temperature 1, top_k 50, top_p 1 (MotionGlot''s own settings).'
      properties:
        temperature:
          type:
          - number
          - 'null'
          format: float
          description: Divides the logits.
          maximum: 1000
          minimum: 0.001
        top_k:
          type:
          - integer
          - 'null'
          description: Keep the k most likely tokens; 0 keeps all.
          minimum: 0
        top_p:
          type:
          - number
          - 'null'
          format: float
          description: Nucleus sampling mass.
          maximum: 1
          minimum: 1e-6
        greedy:
          type: boolean
          description: Always take the most likely token.
      additionalProperties: false
    StreamEvent:
      type: object
      description: 'One server-sent event of a streamed generation (`"stream": true`), as an SSE client reads it.'
      required:
      - event
      - data
      properties:
        event:
          $ref: '#/components/schemas/StreamEventName'
        data:
          type: string
          description: |-
            The event's JSON: `admitted` {id, seed, queue_ms}; `tokens` {sample, gait, tokens} (codes
            as they are drawn); `chunk` {sample, chunk} (frames that can no longer change); `done`
            the body the same request answers with unstreamed; `error` an error body.
    StreamEventName:
      type: string
      enum:
      - admitted
      - tokens
      - chunk
      - done
      - error
tags:
- name: robot
  description: Quadruped robot motion
- name: human
  description: Human motion
- name: service
  description: Health, metrics and metadata
