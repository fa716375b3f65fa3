// HTTP calls to the Countersteer API (docs/api.md). Every call resolves, never throws:
// { ok, status, data } where data is the JSON body, or a synthetic error body when the
// backend cannot be reached (status 0), so panels handle one shape.

const TOKEN_KEY = "countersteer.token";

export function getToken() {
  return localStorage.getItem(TOKEN_KEY) || "";
}

export function setToken(token) {
  if (token) localStorage.setItem(TOKEN_KEY, token);
  else localStorage.removeItem(TOKEN_KEY);
}

export async function request(method, path, body = undefined, { timeoutMs = 5000 } = {}) {
  const headers = {};
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  // A state change says it is this console's own call (the request guard refuses a browser's
  // body-less POST without it: a cross-site page cannot set a custom header without asking).
  if (method !== "GET" && method !== "HEAD") headers["X-Countersteer-Request"] = "1";
  const ctrl = new AbortController();
  const timer = setTimeout(() => ctrl.abort(), timeoutMs);
  try {
    const res = await fetch(path, {
      method,
      headers,
      body: body === undefined ? undefined : JSON.stringify(body),
      signal: ctrl.signal,
      cache: "no-store",
    });
    let data = null;
    const text = await res.text();
    if (text) {
      try {
        data = JSON.parse(text);
      } catch {
        data = { code: "not_json", message: text.slice(0, 200) };
      }
    }
    return { ok: res.ok, status: res.status, data };
  } catch (err) {
    const why = err.name === "AbortError" ? "timed out" : "unreachable";
    return {
      ok: false,
      status: 0,
      data: { code: "unreachable", message: `backend ${why} (${method} ${path})` },
    };
  } finally {
    clearTimeout(timer);
  }
}

// ---- the e-stop's own path
// The console's dedicated e-stop listener (its own socket and thread: it answers whatever the
// web server is doing, README "Safety"); its address comes with every status. A bare POST
// without headers or body is a "simple" cross-origin request: no preflight, nothing to wait for.
let estopUrl = null;

export function setEStopUrl(url) {
  estopUrl = url || null;
}

async function postListener(url, timeoutMs) {
  const ctrl = new AbortController();
  const timer = setTimeout(() => ctrl.abort(), timeoutMs);
  try {
    const res = await fetch(url, { method: "POST", signal: ctrl.signal, cache: "no-store" });
    const data = await res.json().catch(() => ({ message: `HTTP ${res.status}` }));
    return { ok: res.ok, status: res.status, data, via: "listener" };
  } catch (err) {
    return { ok: false, status: 0, data: { code: "unreachable", message: `${url}: ${err}` } };
  } finally {
    clearTimeout(timer);
  }
}

// Both paths at once (the listener and POST /api/estop); the first that confirms wins.
export async function estop({ timeoutMs = 1000 } = {}) {
  const paths = [request("POST", "/api/estop", undefined, { timeoutMs })];
  if (estopUrl) paths.unshift(postListener(estopUrl, timeoutMs));
  return new Promise((resolve) => {
    let pending = paths.length;
    let last = null;
    for (const p of paths) {
      p.then((res) => {
        pending -= 1;
        last = res;
        if (res.ok) resolve(res);
        else if (pending === 0) resolve(last);
      });
    }
  });
}

export const get = (path) => request("GET", path);
export const post = (path, body) => request("POST", path, body);
export const put = (path, body) => request("PUT", path, body);

// One readable sentence for a failed response.
export function errorText(res) {
  const d = res.data || {};
  if (res.status === 401) return "unauthorized: enter the access token (panel 'Access')";
  return d.message || d.code || `HTTP ${res.status}`;
}
