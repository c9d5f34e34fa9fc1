// The MotionGlot REST API as a web app uses it: same-origin fetch, JSON bodies, server-sent
// events read from the fetch response body, and errors turned into sentences.

const KEY_STORAGE = 'motionglot.apiKey';

export function getApiKey() {
  try {
    return localStorage.getItem(KEY_STORAGE) || '';
  } catch {
    return '';
  }
}

export function setApiKey(key) {
  try {
    if (key) localStorage.setItem(KEY_STORAGE, key);
    else localStorage.removeItem(KEY_STORAGE);
  } catch {
    // Storage may be disabled (private windows); the key then lasts for this page only.
  }
  sessionKey = key;
}

let sessionKey = getApiKey();

/** An error with a status (0: no HTTP answer), the API's code and a sentence for people. */
export class ApiError extends Error {
  constructor(status, code, message, detail = '') {
    super(message);
    this.name = 'ApiError';
    this.status = status;
    this.code = code;
    this.detail = detail;
  }
}

const CODE_STATUS = {
  malformed_json: 400,
  unauthorized: 401,
  payload_too_large: 413,
  unsupported_media_type: 415,
  invalid_request: 422,
  overloaded: 429,
  internal: 500,
  unavailable: 503,
  timeout: 504,
};

const STATUS_TEXT = {
  400: 'Bad Request',
  401: 'Unauthorized',
  403: 'Forbidden',
  404: 'Not Found',
  413: 'Payload Too Large',
  415: 'Unsupported Media Type',
  422: 'Unprocessable Content',
  429: 'Too Many Requests',
  500: 'Internal Server Error',
  503: 'Service Unavailable',
  504: 'Gateway Timeout',
};

/** Seconds from a Retry-After header (delta-seconds or an HTTP date), or null. */
export function retryAfterSeconds(value, now = Date.now()) {
  if (value == null || value === '') return null;
  const trimmed = String(value).trim();
  if (/^\d+$/.test(trimmed)) return Number(trimmed);
  const date = Date.parse(trimmed);
  if (Number.isNaN(date)) return null;
  return Math.max(0, Math.ceil((date - now) / 1000));
}

/** The sentence shown for an error answer. */
export function describeError(status, code, message, retryAfter, hadKey) {
  const what = message ? `: ${message}` : '';
  if (status === 401 || code === 'unauthorized') {
    return hadKey
      ? `HTTP 401: API key invalid — check the key in the API key field${what}`
      : `HTTP 401: API key required — enter one in the API key field${what}`;
  }
  if (status === 403) return `HTTP 403: this API key is not allowed to do that${what}`;
  if (status === 429 || code === 'overloaded') {
    const wait = retryAfter != null ? `retry in ${retryAfter} s` : 'retry in a few seconds';
    return `HTTP 429: server busy, ${wait}${what}`;
  }
  const label = status ? `HTTP ${status}${STATUS_TEXT[status] ? ' ' + STATUS_TEXT[status] : ''}` : 'Error';
  const codeText = code ? ` (${code})` : '';
  return `${label}${codeText}${what || ''}`;
}

function headers(accept) {
  const h = { 'content-type': 'application/json', accept };
  if (sessionKey) h.authorization = `Bearer ${sessionKey}`;
  return h;
}

async function errorFromResponse(response) {
  let code = '';
  let message = '';
  const text = await response.text().catch(() => '');
  try {
    const body = JSON.parse(text);
    if (body && body.error) {
      code = String(body.error.code || '');
      message = String(body.error.message || '');
    }
  } catch {
    message = text.trim().slice(0, 300);
  }
  const retry = retryAfterSeconds(response.headers.get('retry-after'));
  return new ApiError(
    response.status,
    code,
    describeError(response.status, code, message, retry, Boolean(sessionKey)),
    message,
  );
}

function networkError(err) {
  if (err && err.name === 'AbortError') return new ApiError(0, 'cancelled', 'Cancelled.');
  return new ApiError(
    0,
    'network',
    `Network failure: the server could not be reached (${err && err.message ? err.message : err}). Is it running?`,
  );
}

async function send(method, path, body, accept, signal) {
  let response;
  try {
    response = await fetch(path, {
      method,
      headers: headers(accept),
      body: body === undefined ? undefined : JSON.stringify(body),
      signal,
    });
  } catch (err) {
    throw networkError(err);
  }
  if (!response.ok) throw await errorFromResponse(response);
  return response;
}

/** GET a JSON document. */
export async function getJson(path, signal) {
  const response = await send('GET', path, undefined, 'application/json', signal);
  return response.json();
}

/** POST a JSON body, answer the parsed JSON. */
export async function postJson(path, body, signal) {
  const response = await send('POST', path, body, 'application/json', signal);
  try {
    return await response.json();
  } catch (err) {
    throw networkError(err);
  }
}

/** POST a JSON body, answer the body as a Blob (BVH downloads). */
export async function postBlob(path, body, accept, signal) {
  const response = await send('POST', path, body, accept, signal);
  return { blob: await response.blob(), headers: response.headers };
}

/**
 * POST with "stream": true and read the server-sent events from the response body.
 * onEvent(name, data) is called for every event; answers the `done` event's body.
 */
export async function postStream(path, body, onEvent, signal) {
  const response = await send('POST', path, { ...body, stream: true }, 'text/event-stream', signal);
  const type = response.headers.get('content-type') || '';
  if (!type.includes('text/event-stream')) {
    // A server that ignores "stream" answers plain JSON: accept that too.
    const json = await response.json();
    onEvent('done', json);
    return json;
  }
  let done = null;
  let failure = null;
  try {
    await readEvents(response.body, (name, data) => {
      if (name === 'done') done = data;
      if (name === 'error') {
        const e = (data && data.error) || {};
        const status = CODE_STATUS[e.code] || 0;
        failure = new ApiError(
          status,
          e.code || 'stream_error',
          describeError(status, e.code, e.message || String(data), null, Boolean(sessionKey)),
          e.message || '',
        );
      }
      onEvent(name, data);
    });
  } catch (err) {
    throw networkError(err);
  }
  if (failure) throw failure;
  if (!done) throw new ApiError(0, 'stream_ended', 'The event stream ended before the result arrived.');
  return done;
}

/** Parses an SSE byte stream (WHATWG rules: event/data fields, blank line dispatches). */
export async function readEvents(stream, dispatch) {
  const reader = stream.getReader();
  const decoder = new TextDecoder();
  let buffer = '';
  let event = '';
  let data = [];
  const flushLine = (line) => {
    if (line === '') {
      if (data.length) {
        const raw = data.join('\n');
        let parsed = raw;
        try {
          parsed = JSON.parse(raw);
        } catch {
          // Non-JSON data is passed on as text.
        }
        dispatch(event || 'message', parsed);
      }
      event = '';
      data = [];
      return;
    }
    if (line.startsWith(':')) return; // comment / keep-alive
    const colon = line.indexOf(':');
    const field = colon < 0 ? line : line.slice(0, colon);
    let value = colon < 0 ? '' : line.slice(colon + 1);
    if (value.startsWith(' ')) value = value.slice(1);
    if (field === 'event') event = value;
    else if (field === 'data') data.push(value);
  };
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buffer += decoder.decode(value, { stream: true });
    let newline;
    while ((newline = buffer.search(/\r\n|\r|\n/)) >= 0) {
      // A lone CR at the end may be the first half of a CRLF split across reads.
      if (newline === buffer.length - 1 && buffer[newline] === '\r') break;
      const line = buffer.slice(0, newline);
      const length = buffer[newline] === '\r' && buffer[newline + 1] === '\n' ? 2 : 1;
      buffer = buffer.slice(newline + length);
      flushLine(line);
    }
  }
  buffer += decoder.decode();
  if (buffer) flushLine(buffer);
  flushLine('');
}
