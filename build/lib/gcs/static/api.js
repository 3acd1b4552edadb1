// The console's REST client: every call goes through api(); a refusal becomes an ApiError
// whose message names the call, the HTTP status and the service's own explanation.

const PREFIX = "/api/v1";
const TOKEN_KEY = "gcs-api-token";

export class ApiError extends Error {
  constructor(status, message, body) {
    super(message);
    this.status = status;
    this.body = body;
  }
}

export function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function setToken(value) {
  if (value) sessionStorage.setItem(TOKEN_KEY, value);
  else sessionStorage.removeItem(TOKEN_KEY);
}

function explain(data, text) {
  // The service answers {"detail": "...", "code": "...", "errors": [...]}; detail names the fields.
  if (data && typeof data.detail === "string") return data.detail;
  if (data && Array.isArray(data.detail)) {
    return data.detail.map((e) => `${(e.loc || []).join(".")}: ${e.msg}`).join("; ");
  }
  return (text || "no message").slice(0, 300);
}

export async function api(method, path, body) {
  const headers = {};
  const secret = token();
  if (secret) headers.Authorization = `Bearer ${secret}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let response;
  try {
    response = await fetch(PREFIX + path, {
      method, headers, body: body === undefined ? undefined : JSON.stringify(body),
    });
  } catch (exc) {
    throw new ApiError(0, `${method} ${path}: the service did not answer (${exc.message})`, null);
  }
  const text = await response.text();
  let data = null;
  try {
    data = text ? JSON.parse(text) : null;
  } catch {
    data = null;
  }
  if (!response.ok) {
    const hint = response.status === 401 ? " (set the API token under Vehicle)"
      : response.status === 403 ? " (this credential lacks the scope named)" : "";
    throw new ApiError(response.status,
      `${method} ${path}: HTTP ${response.status}: ${explain(data, text)}${hint}`, data);
  }
  return data;
}

// Every list endpoint answers one page of its list, oldest first:
// {"items": [...], "total": N, "limit": L, "offset": O}, with ?limit= and ?offset=.
function withQuery(path, query) {
  return path + (path.includes("?") ? "&" : "?") + query;
}

// Every entry of a list, `limit` at a time. Without `limit` the first page is asked for
// without paging parameters, so that a poll of a short list is answered from the service's
// read cache.
export async function apiAll(path, limit) {
  const sized = limit ? withQuery(path, `limit=${limit}`) : path;
  let page = await api("GET", sized);
  const items = [...page.items];
  while (page.items.length && items.length < page.total) {
    page = await api("GET", withQuery(sized, `offset=${items.length}`));
    items.push(...page.items);
  }
  return items;
}

// The newest entry of a list (null when it is empty), in at most two requests.
export async function apiLast(path) {
  const first = await api("GET", withQuery(path, "limit=1"));
  if (first.total <= 1) return first.items[0] || null;
  const last = await api("GET", withQuery(path, `limit=1&offset=${first.total - 1}`));
  return last.items[0] || null;
}

export function streamUrl() {
  // A browser's websocket cannot send headers: the token goes as ?access_token= (needed only
  // when the service requires a read credential).
  const scheme = location.protocol === "https:" ? "wss:" : "ws:";
  const secret = token();
  const query = secret ? `?access_token=${encodeURIComponent(secret)}` : "";
  return `${scheme}//${location.host}${PREFIX}/stream${query}`;
}

export async function credentialState() {
  // What the tab's credential allows, as a line for the console.
  if (!token()) return "no credential: writes will be refused";
  try {
    const me = await api("GET", "/credentials/me");
    const mission = me.mission_id ? ` (mission ${me.mission_id})` : "";
    return `credential "${me.name}": ${me.scopes.join(", ")}${mission}`;
  } catch (exc) {
    return `credential refused: ${exc.message}`;
  }
}
