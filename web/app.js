/*
 * l2rsi dashboard: maps, their semantic tiles, and live localisation sessions.
 *
 * Plain script, no build step. Needs Leaflet (global `L`) loaded first. Everything talks to
 * the /v1 API with a bearer key, which is why tiles are fetched by hand instead of <img src>.
 * Coordinates inside Leaflet are the map's UTM metres: latlng.lng = easting, latlng.lat = northing.
 */
(function () {
  'use strict';

  const KEY_STORE = 'l2rsi.key';
  const LIST_POLL_MS = 2000;
  const SESSION_POLL_MS = 1000;
  const DENSITY_MS = 2000;
  const DENSITY_CELL_M = 10;
  const FIRST_FIX_VIEW_M = 800;
  const COLORS = { est: '#1d6fe0', truth: '#16a34a', cand: '#f28c18', track: '#1d6fe0', submap: '#7c3aed' };

  // ---------------------------------------------------------------- geodesy

  /**
   * UTM (WGS84) → geographic, by the Krüger series (3rd order in n; error far below 1e-9°).
   * `epsg` is 326zz (north) or 327zz (south). Returns [lon, lat] in degrees.
   */
  function utmToLonLat(epsg, e, n) {
    const zone = epsg % 100;
    const south = Math.floor(epsg / 100) === 327;
    const a = 6378137;
    const f = 1 / 298.257223563;
    const k0 = 0.9996;
    const n1 = f / (2 - f);
    const n2 = n1 * n1;
    const n3 = n2 * n1;
    // Rectifying radius, then the series for ξ',η' → ξ,η and for the conformal → geodetic latitude.
    const A = (a / (1 + n1)) * (1 + n2 / 4 + (n2 * n2) / 64);
    const beta = [n1 / 2 - (2 / 3) * n2 + (37 / 96) * n3, n2 / 48 + n3 / 15, (17 / 480) * n3];
    const delta = [2 * n1 - (2 / 3) * n2 - 2 * n3, (7 / 3) * n2 - (8 / 5) * n3, (56 / 15) * n3];
    const xi0 = (n - (south ? 10000000 : 0)) / (k0 * A);
    const eta0 = (e - 500000) / (k0 * A);
    let xi = xi0;
    let eta = eta0;
    for (let j = 1; j <= 3; j++) {
      xi -= beta[j - 1] * Math.sin(2 * j * xi0) * Math.cosh(2 * j * eta0);
      eta -= beta[j - 1] * Math.cos(2 * j * xi0) * Math.sinh(2 * j * eta0);
    }
    const chi = Math.asin(Math.sin(xi) / Math.cosh(eta));
    let phi = chi;
    for (let j = 1; j <= 3; j++) phi += delta[j - 1] * Math.sin(2 * j * chi);
    const lon0 = zone * 6 - 183;
    const deg = 180 / Math.PI;
    return [lon0 + Math.atan2(Math.sinh(eta), Math.cos(xi)) * deg, phi * deg];
  }

  const toLatLng = (e, n) => L.latLng(n, e);

  // Exposed early so tests (and the console) can use the maths without a map.
  const api = { map: null, showCoords, utmToLonLat, toLatLng };
  if (typeof window !== 'undefined') window.l2rsi = api;
  if (typeof document === 'undefined') return; // loaded outside a browser (node unit test)

  // ---------------------------------------------------------------- DOM helpers

  const $ = (sel, root = document) => root.querySelector(sel);
  const enc = encodeURIComponent;

  /** h('a', {href: '#', class: 'x'}, 'text', child) — builds DOM without innerHTML (names come from the server). */
  function h(tag, attrs, ...kids) {
    const el = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v == null || v === false) continue;
      if (k === 'class') el.className = v;
      else if (k === 'dataset') Object.assign(el.dataset, v);
      else el.setAttribute(k, v === true ? '' : v);
    }
    for (const kid of kids.flat(Infinity)) if (kid != null) el.append(kid instanceof Node ? kid : String(kid));
    return el;
  }

  const fmt = (v, d = 1) => (typeof v === 'number' && isFinite(v) ? v.toFixed(d) : '—');
  const num = (v) => (typeof v === 'number' && isFinite(v) ? String(v) : '');
  const clamp = (v, lo, hi) => Math.min(hi, Math.max(lo, v));

  function fmtLonLat(lon, lat) {
    return `${Math.abs(lat).toFixed(5)}° ${lat >= 0 ? 'N' : 'S'}, ${Math.abs(lon).toFixed(5)}° ${lon >= 0 ? 'E' : 'W'}`;
  }

  function age(ms) {
    const s = Math.max(0, Math.round((Date.now() - ms) / 1000));
    if (s < 90) return `${s} s ago`;
    if (s < 5400) return `${Math.round(s / 60)} min ago`;
    if (s < 172800) return `${Math.round(s / 3600)} h ago`;
    return `${Math.round(s / 86400)} d ago`;
  }

  // ---------------------------------------------------------------- auth and API

  const apiKey = () => sessionStorage.getItem(KEY_STORE) || '';
  const authHeaders = () => ({ Authorization: `Bearer ${apiKey()}` });

  /** Moves `key=…` from the fragment into sessionStorage, so it never lingers in the address bar or history. */
  function takeKeyFromUrl() {
    const raw = location.hash.replace(/^#/, '');
    const q = raw.indexOf('?');
    let path = q >= 0 ? raw.slice(0, q) : raw;
    let query = q >= 0 ? raw.slice(q + 1) : '';
    if (q < 0 && /^key=/.test(raw)) [path, query] = ['', raw]; // "#key=…" without a route
    // Parsed by hand: URLSearchParams would turn a '+' in the key into a space.
    const params = query.split('&').filter(Boolean);
    const keyParam = params.find((p) => p.startsWith('key='));
    if (!keyParam) return;
    sessionStorage.setItem(KEY_STORE, decodeURIComponent(keyParam.slice(4)));
    const rest = params.filter((p) => p !== keyParam).join('&');
    history.replaceState(null, '', `${location.pathname}${location.search}#${path || '/'}${rest ? '?' + rest : ''}`);
  }

  class ApiError extends Error {
    constructor(status, code, message) {
      super(message);
      this.status = status;
      this.code = code;
    }
  }

  async function toApiError(res) {
    let code = `http_${res.status}`;
    let message = `${res.status} ${res.statusText || 'error'} (${new URL(res.url).pathname})`;
    try {
      const body = await res.json();
      if (body && body.error) {
        code = body.error.code || code;
        message = body.error.message || message;
      }
    } catch (_) {
      /* not JSON: keep the status line */
    }
    return new ApiError(res.status, code, message);
  }

  async function getJson(path, signal) {
    if (!apiKey()) throw new ApiError(401, 'no_key', 'An API key is needed.');
    const res = await fetch(path, { headers: { ...authHeaders(), Accept: 'application/json' }, signal });
    if (!res.ok) throw await toApiError(res);
    return res.json();
  }

  // ---------------------------------------------------------------- error banner and key form

  let errorSource = null;

  /** `source` lets a poller clear its own error when it recovers without hiding someone else's. */
  function showError(message, source) {
    errorSource = source || null;
    $('#error-text').textContent = message;
    $('#error').hidden = false;
  }

  function clearError(source) {
    if (source && source !== errorSource) return;
    errorSource = null;
    $('#error').hidden = true;
    $('#error-text').textContent = '';
  }

  function report(err, source) {
    if (!err || err.name === 'AbortError') return;
    if (err.status === 401 || err.status === 403) needAuth(err.message);
    else showError(err.message || String(err), source);
  }

  /** Stops the page (its pollers would only collect more 401s) and asks for a key. */
  function needAuth(message) {
    const form = $('#auth');
    if (message) showError(message, 'auth');
    if (!form.hidden) return;
    teardown();
    mapsPromise = null;
    $('#view').replaceChildren(); // nothing stale behind the form
    document.body.dataset.view = 'auth';
    form.hidden = false;
    $('#auth-key').focus();
  }

  function onAuthSubmit(ev) {
    ev.preventDefault();
    const key = $('#auth-key').value.trim();
    if (!key) return;
    sessionStorage.setItem(KEY_STORE, key);
    $('#auth-key').value = '';
    $('#auth').hidden = true;
    clearError();
    route(true);
  }

  // ---------------------------------------------------------------- maps list and top bar

  let mapsPromise = null;

  function loadMaps() {
    if (!mapsPromise) {
      mapsPromise = getJson('/v1/maps').then((r) => r.maps || []);
      mapsPromise.catch(() => (mapsPromise = null)); // retry on the next route
    }
    return mapsPromise;
  }

  function updateTopbar(r, maps) {
    const sel = $('#map-select');
    if (maps) {
      sel.replaceChildren(...maps.map((m) => h('option', { value: m.name }, m.name)));
      if (r.map && !maps.some((m) => m.name === r.map)) sel.append(h('option', { value: r.map }, `${r.map} (unknown)`));
    }
    const name = r.map || (maps && maps[0] && maps[0].name) || sel.value || '';
    if (name) sel.value = name;
    $('#nav-map').href = name ? `#/map/${enc(name)}` : '#/';
    $('#nav-sessions').href = name ? `#/sessions/${enc(name)}` : '#/';
    $('#nav-map').classList.toggle('active', r.page === 'map');
    $('#nav-sessions').classList.toggle('active', r.page === 'sessions');
  }

  function onMapSelect() {
    const name = $('#map-select').value;
    const page = current && current.route.page === 'sessions' ? 'sessions' : 'map';
    if (name) location.hash = `#/${page}/${enc(name)}`;
  }

  // ---------------------------------------------------------------- routing

  function parseHash() {
    const path = location.hash.replace(/^#/, '').split('?')[0];
    let parts;
    try {
      parts = path.split('/').filter(Boolean).map(decodeURIComponent);
    } catch (_) {
      return { page: 'notfound' };
    }
    if (!parts.length) return { page: 'home' };
    if (parts[0] === 'map' && parts.length === 2) return { page: 'map', map: parts[1] };
    if (parts[0] === 'sessions' && (parts.length === 2 || parts.length === 3))
      return { page: 'sessions', map: parts[1], session: parts[2] || null };
    return { page: 'notfound' };
  }

  let current = null; // { route, view }

  function teardown() {
    if (!current) return;
    current.view.destroy();
    current = null;
    api.map = null;
    coordsEpsg = null;
  }

  function route(force) {
    const r = parseHash();
    updateTopbar(r);
    if (!apiKey()) return needAuth();
    $('#auth').hidden = true;
    // Same page and map: let the page adjust (e.g. another session) instead of rebuilding the map.
    if (!force && current && current.view.update && current.route.page === r.page && current.route.map === r.map) {
      current.route = r;
      current.view.update(r);
      return;
    }
    teardown();
    clearError();
    document.body.dataset.view = r.page;
    document.body.dataset.map = r.map || '';
    const make = { home: homeView, map: mapView, sessions: sessionsView }[r.page] || notFoundView;
    current = { route: r, view: make(r) };
    loadMaps()
      .then((maps) => updateTopbar(parseHash(), maps))
      .catch((e) => report(e, 'maps'));
  }

  /** A page's lifetime: `signal` aborts its requests, `alive` guards late responses. */
  function newView(templateId) {
    const ctl = new AbortController();
    const view = {
      alive: true,
      signal: ctl.signal,
      map: null,
      stops: [],
      destroy() {
        view.alive = false;
        ctl.abort();
        view.stops.forEach((stop) => stop());
        if (view.map) view.map.remove();
      },
    };
    const tpl = document.getElementById(templateId);
    $('#view').replaceChildren(tpl ? tpl.content.cloneNode(true) : '');
    return view;
  }

  /** Runs `fn` every `ms` measured from the start of the previous run, never two at once. */
  function poller(view, fn, ms) {
    let timer = null;
    let busy = false;
    let again = false;
    let stopped = false;
    async function tick() {
      clearTimeout(timer);
      timer = null;
      if (stopped) return;
      if (busy) return void (again = true);
      busy = true;
      const t0 = Date.now();
      try {
        await fn();
      } finally {
        busy = false;
      }
      if (stopped) return;
      if (again) {
        again = false;
        return tick();
      }
      timer = setTimeout(tick, Math.max(0, ms - (Date.now() - t0)));
    }
    view.stops.push(() => {
      stopped = true;
      clearTimeout(timer);
    });
    tick();
    return { now: tick };
  }

  // ---------------------------------------------------------------- Leaflet base map

  let AuthTiles = null;

  function bumpTiles() {
    document.body.dataset.tilesLoaded = String((parseInt(document.body.dataset.tilesLoaded, 10) || 0) + 1);
  }

  /** Grid layer that fetches tiles with the bearer header and shows them from blob URLs. */
  function authTiles(mapName, options) {
    if (!AuthTiles) {
      AuthTiles = L.GridLayer.extend({
        initialize(name, opts) {
          this._mapName = name;
          L.GridLayer.prototype.initialize.call(this, opts);
          // A tile scrolled away before it arrived: drop its request.
          this.on('tileunload', (ev) => ev.tile._abort && ev.tile._abort.abort());
        },
        createTile(coords, done) {
          const img = document.createElement('img');
          img.alt = '';
          img.setAttribute('role', 'presentation');
          const ctl = new AbortController();
          img._abort = ctl;
          const url = `/v1/maps/${enc(this._mapName)}/tiles/${coords.z}/${coords.x}/${coords.y}.png`;
          const fail = (err) => {
            img.style.visibility = 'hidden'; // no broken-image box
            done(err, img);
          };
          fetch(url, { headers: authHeaders(), signal: ctl.signal })
            .then(async (res) => {
              if (res.ok) return res.blob();
              const err = await toApiError(res);
              if (res.status !== 404) report(err, 'tiles'); // 404: outside the raster, leave it empty
              throw err;
            })
            .then((blob) => {
              const src = URL.createObjectURL(blob);
              img.onload = () => {
                URL.revokeObjectURL(src);
                bumpTiles();
                done(null, img);
              };
              img.onerror = () => {
                URL.revokeObjectURL(src);
                fail(new Error(`tile ${coords.z}/${coords.x}/${coords.y} is not an image`));
              };
              img.src = src;
            })
            .catch((err) => {
              if (err.name !== 'AbortError') fail(err);
            });
          return img;
        },
      });
    }
    return new AuthTiles(mapName, options);
  }

  let coordsEpsg = null;

  /** Sets the read-out for a map coordinate; the browser test calls it instead of moving the mouse. */
  function showCoords(e, n) {
    const el = document.getElementById('coords');
    if (!el || !coordsEpsg) return null;
    e = Number(e);
    n = Number(n);
    const [lon, lat] = utmToLonLat(coordsEpsg, e, n);
    el.textContent = `E ${e.toFixed(1)}  N ${n.toFixed(1)} (EPSG:${coordsEpsg}) · ${fmtLonLat(lon, lat)}`;
    Object.assign(el.dataset, { e: String(e), n: String(n), lon: String(lon), lat: String(lat) });
    return { e, n, lon, lat };
  }

  function fillClassLegend(classes) {
    for (const ul of document.querySelectorAll('.legend.classes')) {
      ul.replaceChildren(
        ...(classes || []).map((c) =>
          h('li', {}, h('span', { class: 'sw', style: `background:${c.color}` }), ` ${c.name}`),
        ),
      );
    }
  }

  /**
   * The map with its tiles, in a CRS where one unit is one metre: zoom z has
   * pixel_m·2^(max_zoom−z) m/px and pixels count from the raster's top-left (min_e, max_n).
   */
  async function baseMap(view, mapName) {
    const meta = await getJson(`/v1/maps/${enc(mapName)}/tiles`, view.signal);
    if (!view.alive) return null;
    const res0 = meta.pixel_m * 2 ** meta.max_zoom;
    const crs = L.extend({}, L.CRS.Simple, {
      transformation: new L.Transformation(1 / res0, -meta.min_e / res0, -1 / res0, meta.max_n / res0),
    });
    const bounds = L.latLngBounds(
      toLatLng(meta.min_e, meta.max_n - meta.height * meta.pixel_m),
      toLatLng(meta.min_e + meta.width * meta.pixel_m, meta.max_n),
    );
    const maxZoom = meta.max_zoom + 2;
    const map = L.map('map', { crs, minZoom: 0, maxZoom, maxBounds: bounds.pad(1) });
    view.map = map;
    api.map = map;
    authTiles(mapName, {
      tileSize: meta.tile_px || 256,
      minZoom: 0,
      maxNativeZoom: meta.max_zoom,
      maxZoom,
      bounds, // no requests for tiles that cannot exist
      className: 'l2rsi-tiles',
    }).addTo(map);
    L.control.scale({ imperial: false, maxWidth: 160 }).addTo(map);
    map.attributionControl.setPrefix('Leaflet');
    map.fitBounds(bounds);
    coordsEpsg = meta.epsg;
    map.on('mousemove', (ev) => showCoords(ev.latlng.lng, ev.latlng.lat));
    fillClassLegend(meta.classes);
    return { map, meta, bounds, res0 };
  }

  // ---------------------------------------------------------------- home: list of maps

  /** Rows of the home page's import table: running imports with their progress, then ended ones. */
  function jobRow(j) {
    const pct = j.total ? Math.floor((100 * j.done) / j.total) : 0;
    const progress = j.state === 'running' && j.total
      ? [h('progress', { max: j.total, value: j.done }), ` ${j.done}/${j.total} submaps (${pct} %)`]
      : [j.total != null ? `${j.done}/${j.total} submaps` : '—'];
    return h('tr', {},
      h('td', { class: 'name' }, j.map),
      h('td', { class: `state-${j.state}` }, j.state === 'running' ? `running (${j.phase})` : j.state),
      h('td', {}, ...progress),
      h('td', {}, j.source),
      h('td', {}, new Date(j.created_at_ms).toLocaleString()),
      h('td', {}, j.error ? `${j.error.code}: ${j.error.message}` : ''));
  }

  function homeView() {
    const view = newView('tpl-home');
    let succeeded = null; // ids of the succeeded jobs at the last poll (null before the first)
    // Imports (GET /v1/jobs): polled every 2 s; the map list reloads when an import succeeds
    // (also one that started and ended between two polls).
    poller(view, async () => {
      try {
        const { jobs } = await getJson('/v1/jobs?limit=20', view.signal);
        if (!view.alive) return;
        $('.home .imports').hidden = jobs.length === 0;
        $('.home .jobs tbody').replaceChildren(...jobs.map(jobRow));
        const now = new Set(jobs.filter((j) => j.state === 'succeeded').map((j) => j.id));
        if (succeeded && [...now].some((id) => !succeeded.has(id))) showMaps(true); // a new map
        succeeded = now;
        clearError('jobs');
      } catch (e) {
        if (e.name !== 'AbortError') report(e, 'jobs');
      }
    }, 2000);
    function showMaps(fresh) {
      if (fresh) mapsPromise = null;
      loadMaps().then((maps) => {
        if (!view.alive) return;
        $('.home .empty').hidden = maps.length > 0;
        const row = (m) => [
          h('td', { class: 'name' }, m.name),
          h('td', {}, `EPSG:${m.epsg}`),
          h('td', { class: 'num' }, m.submap_count),
          h('td', {}, m.model_name || '—'),
          h('td', {}, m.raster ? `${m.raster.width}×${m.raster.height} px, ${m.raster.pixel_m} m/px` : '—'),
          h('td', {}, m.created_at_ms ? new Date(m.created_at_ms).toLocaleString() : '—'),
          h('td', { class: 'links' }, h('a', { href: `#/map/${enc(m.name)}` }, 'Map'), ' ',
            h('a', { href: `#/sessions/${enc(m.name)}` }, 'Sessions')),
        ];
        $('.home .maps tbody').replaceChildren(...maps.map((m) => h('tr', {}, row(m))));
      }).catch((e) => report(e, 'maps'));
    }
    showMaps(false);
    return view;
  }

  function notFoundView() {
    const view = newView(null);
    $('#view').append(h('section', { class: 'home' }, h('h1', {}, 'Not found'), h('p', {}, h('a', { href: '#/' }, 'All maps'))));
    return view;
  }

  // ---------------------------------------------------------------- map page

  function mapView(r) {
    const view = newView('tpl-map');
    $('.map-title').textContent = r.map;
    baseMap(view, r.map)
      .then((base) => {
        if (!base) return;
        const { map, meta } = base;
        $('.map-meta').textContent =
          `EPSG:${meta.epsg} · ${meta.width}×${meta.height} px at ${meta.pixel_m} m/px · zoom 0–${meta.max_zoom}`;
        const toggle = $('#submaps-toggle');
        const note = $('#submaps-note');
        const renderer = L.canvas({ padding: 0.2 }); // thousands of markers: canvas, not SVG
        const layer = L.featureGroup().addTo(map);
        layer.on('click', (ev) => {
          const s = (ev.propagatedFrom || ev.layer).submap;
          L.popup()
            .setLatLng(ev.latlng)
            .setContent(h('div', {}, h('b', {}, `Submap ${s.submap}`), h('br'), `E ${fmt(s.easting)}  N ${fmt(s.northing)}`))
            .openOn(map);
        });
        let token = 0; // only the newest request may draw
        async function refresh() {
          const mine = ++token;
          if (!toggle.checked) {
            layer.clearLayers();
            note.textContent = '';
            return;
          }
          const b = map.getBounds();
          const bbox = [b.getWest(), b.getSouth(), b.getEast(), b.getNorth()].map((v) => v.toFixed(1)).join(',');
          try {
            const res = await getJson(`/v1/maps/${enc(r.map)}/submaps?bbox=${bbox}&limit=5000`, view.signal);
            if (mine !== token || !view.alive) return;
            clearError('submaps');
            layer.clearLayers();
            for (const s of res.submaps || []) {
              const m = L.circleMarker(toLatLng(s.easting, s.northing), { renderer, radius: 3, color: COLORS.submap, weight: 1, fillOpacity: 0.6 });
              m.submap = s;
              layer.addLayer(m);
            }
            const count = (res.submaps || []).length;
            note.textContent = res.truncated ? `${count} shown — zoom in to see all` : `${count} submap centres in view`;
          } catch (e) {
            report(e, 'submaps');
          }
        }
        toggle.addEventListener('change', refresh);
        map.on('moveend', refresh);
      })
      .catch((e) => report(e, 'tiles'));
    return view;
  }

  // ---------------------------------------------------------------- sessions page

  /** Points of the k·σ ellipse of a 2×2 covariance (m², E/N axes) around (e, n). */
  function ellipseLatLngs(e, n, cov, k, count) {
    const [[a, b], [, d]] = cov;
    const mid = (a + d) / 2;
    const rad = Math.hypot((a - d) / 2, b);
    const r1 = k * Math.sqrt(Math.max(mid + rad, 0));
    const r2 = k * Math.sqrt(Math.max(mid - rad, 0));
    const th = 0.5 * Math.atan2(2 * b, a - d); // direction of the major axis from east
    const [c, s] = [Math.cos(th), Math.sin(th)];
    const pts = [];
    for (let i = 0; i < count; i++) {
      const t = (2 * Math.PI * i) / count;
      const [x, y] = [r1 * Math.cos(t), r2 * Math.sin(t)];
      pts.push(toLatLng(e + x * c - y * s, n + x * s + y * c));
    }
    return pts;
  }

  /** Density grid → transparent-to-red canvas (yellow → red, alpha grows with value/max). */
  function densityCanvas(g) {
    const canvas = document.createElement('canvas');
    canvas.width = g.width;
    canvas.height = g.height;
    const ctx = canvas.getContext('2d');
    const img = ctx.createImageData(g.width, g.height);
    const inv = g.max > 0 ? 1 / g.max : 0;
    const values = g.values || [];
    for (let i = 0; i < g.width * g.height; i++) {
      const t = clamp((values[i] || 0) * inv, 0, 1);
      // STPE's mixtures leave a broad low floor: keep it faint so the map stays readable.
      if (t < 0.05) continue;
      img.data[4 * i] = 255;
      img.data[4 * i + 1] = Math.round(230 * (1 - t));
      img.data[4 * i + 2] = 0;
      img.data[4 * i + 3] = Math.round(255 * 0.75 * Math.pow(t, 1.5));
    }
    ctx.putImageData(img, 0, 0);
    return canvas;
  }

  const newest = (list) => list.reduce((best, s) => (s.created_at_ms > best.created_at_ms ? s : best), list[0]);

  function sessionsView(r) {
    const view = newView('tpl-sessions');
    const mapName = r.map;
    const st = {
      followNewest: !r.session,
      selected: null,
      list: [],
      updates: 0,
      // per selected session:
      lastSeq: undefined,
      firstFix: true,
      truth: new Map(), // seq → [e, n], accumulated over polls
      densityAt: 0,
      densityBusy: false,
    };
    const status = $('#session-status');
    const badge = $('#trust-badge');
    const densityNote = $('#density-note');
    $('#follow-newest').checked = st.followNewest;
    $('#follow-newest').addEventListener('change', (ev) => {
      st.followNewest = ev.target.checked;
      // The hash holds the choice: no id = follow newest; unticking pins the current session.
      if (st.followNewest) location.hash = `#/sessions/${enc(mapName)}`;
      else if (st.selected) location.hash = `#/sessions/${enc(mapName)}/${enc(st.selected)}`;
    });
    const followVehicle = $('#follow-vehicle');

    let L_ = null; // overlay layers, once the map exists
    let sessionPoll = null;

    function select(id) {
      if (!id || id === st.selected) return;
      st.selected = id;
      Object.assign(st, { lastSeq: undefined, firstFix: true, truth: new Map(), densityAt: 0 });
      if (L_) clearOverlays();
      renderList();
      if (sessionPoll) sessionPoll.now();
    }

    function renderList() {
      const ul = $('#sessions-list');
      $('.panel h3 .count').textContent = st.list.length ? `(${st.list.length})` : '';
      if (!st.list.length) {
        ul.replaceChildren(h('li', { class: 'note' }, 'No sessions on this map yet.'));
        return;
      }
      ul.replaceChildren(
        ...st.list.map((s) =>
          h(
            'li',
            { class: s.id === st.selected ? 'selected' : null, dataset: { id: s.id } },
            h(
              'a',
              { href: `#/sessions/${enc(mapName)}/${enc(s.id)}`, title: s.id },
              h('span', { class: 'sid' }, s.id.slice(0, 8)),
              h('span', { class: 'refiner' }, s.refiner),
              h('span', { class: 'qc' }, `${s.query_count} q`),
              h('span', { class: s.trusted ? 'flag ok' : 'flag' }, s.trusted ? 'trusted' : '—'),
              h('span', { class: 'age' }, age(s.updated_at_ms)),
            ),
          ),
        ),
      );
    }

    async function pollList() {
      try {
        const res = await getJson(`/v1/maps/${enc(mapName)}/sessions?limit=50`, view.signal);
        if (!view.alive) return;
        clearError('sessions');
        st.list = res.sessions || [];
        if (st.followNewest && st.list.length) select(newest(st.list).id);
        renderList();
      } catch (e) {
        report(e, 'sessions');
      }
    }

    function clearOverlays() {
      for (const k of ['track', 'truthTrail', 'truthMarker', 'ellipse', 'estimate']) L_[k].remove();
      L_.candidates.clearLayers();
      if (L_.density) L_.density.remove();
      L_.density = null;
      densityNote.textContent = '';
    }

    // The server sends lon/lat; older answers may not, so fall back to our own inverse.
    const estLonLat = (est) =>
      typeof est.lon === 'number' ? [est.lon, est.lat] : utmToLonLat(coordsEpsg || 32600, est.easting, est.northing);

    function setStatus(s) {
      const last = s.last || null;
      const est = last && last.estimate;
      const trusted = !!(last && last.trusted);
      const errorM = last && typeof last.error_m === 'number' ? last.error_m : null;
      badge.textContent = trusted ? 'TRUSTED' : 'not trusted yet';
      badge.className = `badge ${trusted ? 'trusted' : 'untrusted'}`;
      const t = (last && last.timings) || {};
      const rows = [
        ['Session', h('code', {}, s.id)],
        ['Refiner', s.refiner],
        ['Seq', last ? last.seq : '—'],
        ['Queries', s.query_count],
        ['Estimate', est ? `E ${fmt(est.easting)}  N ${fmt(est.northing)}` : 'none yet'],
        ['Lon/lat', est ? fmtLonLat(...estLonLat(est)) : '—'],
        ['σ major', est ? `${fmt(est.sigma_major_m)} m` : '—'],
        ['Margin', last ? fmt(last.margin, 3) : '—'],
        ['Error to truth', errorM != null ? `${fmt(errorM)} m` : last && last.truth ? '—' : 'no truth sent'],
        ['Window', last ? `${last.used_queries} of ${last.window_queries} queries` : '—'],
        [
          'Timings',
          last && last.timings
            ? `bev ${fmt(t.bev_ms)} · embed ${fmt(t.embed_ms)} · search ${fmt(t.search_ms)} · refine ${fmt(t.refine_ms)} ms`
            : '—',
        ],
      ];
      status.replaceChildren(h('dl', {}, rows.map(([k, v]) => [h('dt', {}, k), h('dd', {}, v)])));
      Object.assign(status.dataset, {
        session: s.id,
        seq: last ? String(last.seq) : '',
        trusted: String(trusted),
        estE: est ? num(est.easting) : '',
        estN: est ? num(est.northing) : '',
        sigma: est ? num(est.sigma_major_m) : '',
        errorM: errorM != null ? String(errorM) : '',
        updates: String(st.updates),
      });
    }

    function draw(s) {
      const { map } = L_;
      const last = s.last || null;
      const est = last && last.estimate;

      // Candidates: area ∝ share, opacity relative to the best one.
      L_.candidates.clearLayers();
      const refined = (last && last.refined) || [];
      const shareOf = (c) => (typeof c.share === 'number' ? c.share : 1 / refined.length);
      const best = Math.max(1e-9, ...refined.map(shareOf));
      for (const c of refined) {
        const share = shareOf(c);
        L.circleMarker(toLatLng(c.easting, c.northing), {
          radius: 4 + 16 * Math.sqrt(share),
          color: COLORS.cand,
          weight: 1.5,
          fillColor: COLORS.cand,
          fillOpacity: 0.15 + 0.6 * (share / best),
        })
          .bindTooltip(
            `#${c.rank} · submap ${c.submap}` + (typeof c.share === 'number' ? ` · ${(100 * c.share).toFixed(1)} %` : ''),
            { direction: 'top' },
          )
          .addTo(L_.candidates);
      }

      if (est) {
        const at = toLatLng(est.easting, est.northing);
        L_.estimate.setLatLng(at).addTo(map);
        const cov = Array.isArray(est.cov) && est.cov.length === 2 ? est.cov : [[est.sigma_major_m ** 2, 0], [0, est.sigma_major_m ** 2]];
        L_.ellipse.setLatLngs(ellipseLatLngs(est.easting, est.northing, cov, 2, 48)).addTo(map);
        // The track is relative (origin at the first query): hang it on the estimate via the current point.
        if (Array.isArray(s.track) && Array.isArray(last.track)) {
          const [tx, ty] = last.track;
          L_.track.setLatLngs(s.track.map((p) => toLatLng(est.easting + p[1] - tx, est.northing + p[2] - ty))).addTo(map);
        }
      } else {
        for (const k of ['track', 'ellipse', 'estimate']) L_[k].remove();
      }

      if (last && last.truth) st.truth.set(last.seq, [last.truth.easting, last.truth.northing]);
      if (st.truth.size) {
        const pts = [...st.truth.entries()].sort((p, q) => p[0] - q[0]).map(([, [e, n]]) => toLatLng(e, n));
        L_.truthTrail.setLatLngs(pts).addTo(map);
        L_.truthMarker.setLatLng(pts[pts.length - 1]).addTo(map);
      }
      L_.estimate.bringToFront();

      if (last) st.updates += 1;
      setStatus(s);

      if (est && followVehicle.checked) {
        const at = toLatLng(est.easting, est.northing);
        if (st.firstFix) {
          // The zoom whose shorter side shows closest to FIRST_FIX_VIEW_M (zoom z has res0/2^z m/px).
          const size = map.getSize();
          const z = Math.round(Math.log2((L_.res0 * Math.min(size.x, size.y)) / FIRST_FIX_VIEW_M));
          map.setView(at, clamp(z, map.getMinZoom(), map.getMaxZoom()), { animate: false });
        } else {
          map.panTo(at, { animate: true, duration: 0.4 });
        }
        st.firstFix = false;
      }
    }

    async function refreshDensity(s, seqChanged) {
      const est = s.last && s.last.estimate;
      if (!est) return;
      if (st.densityBusy || (!seqChanged && Date.now() - st.densityAt < DENSITY_MS)) return;
      st.densityBusy = true;
      st.densityAt = Date.now();
      // 600–1200 m square, wider when the estimate is vague; snapped to the grid so cells don't shimmer.
      const half = clamp(4 * (est.sigma_major_m || 0), 300, 600);
      const c = DENSITY_CELL_M;
      const [ce, cn] = [Math.round(est.easting / c) * c, Math.round(est.northing / c) * c];
      const bbox = [ce - half, cn - half, ce + half, cn + half].map((v) => v.toFixed(1)).join(',');
      try {
        const g = await getJson(`/v1/sessions/${enc(s.id)}/density?bbox=${bbox}&cell_m=${c}`, view.signal);
        if (!view.alive || s.id !== st.selected || !g.width || !g.height) return;
        const bounds = L.latLngBounds(
          toLatLng(g.min_e, g.max_n - g.height * g.cell_m),
          toLatLng(g.min_e + g.width * g.cell_m, g.max_n),
        );
        // Swap in the new image only once it has loaded, so the overlay never blinks.
        const next = L.imageOverlay(densityCanvas(g).toDataURL(), bounds, { pane: 'density', interactive: false, className: 'l2rsi-density' });
        const old = L_.density;
        L_.density = next;
        next.once('load', () => old && old.remove());
        next.addTo(L_.map);
        densityNote.textContent = '';
      } catch (e) {
        // A refiner without a density (or a session without an estimate) is not a page error.
        if (e.status === 401 || e.status === 403) report(e);
        else if (e.name !== 'AbortError') densityNote.textContent = `Density unavailable: ${e.message}`;
      } finally {
        st.densityBusy = false;
      }
    }

    async function pollSession() {
      const id = st.selected;
      if (!id) return;
      try {
        const s = await getJson(`/v1/sessions/${enc(id)}?track=true`, view.signal);
        if (!view.alive || id !== st.selected) return;
        clearError('session');
        const seq = s.last_seq != null ? s.last_seq : null;
        const changed = seq !== st.lastSeq;
        if (changed) {
          st.lastSeq = seq;
          draw(s);
        }
        refreshDensity(s, changed);
      } catch (e) {
        report(e, 'session');
      }
    }

    baseMap(view, mapName)
      .then((base) => {
        if (!base) return;
        const { map } = base;
        // Heat map between the tiles (200) and the vectors (400).
        map.createPane('density').style.zIndex = 350;
        map.getPane('density').style.pointerEvents = 'none';
        L_ = {
          map,
          res0: base.res0,
          density: null,
          candidates: L.featureGroup().addTo(map),
          track: L.polyline([], { color: COLORS.track, weight: 3, dashArray: '8 6', opacity: 0.9 }),
          truthTrail: L.polyline([], { color: COLORS.truth, weight: 1.5, opacity: 0.9 }),
          truthMarker: L.circleMarker([0, 0], { radius: 6, color: '#fff', weight: 2, fillColor: COLORS.truth, fillOpacity: 1 }).bindTooltip('truth'),
          ellipse: L.polygon([], { color: COLORS.est, weight: 1.5, fillColor: COLORS.est, fillOpacity: 0.12 }),
          estimate: L.circleMarker([0, 0], { radius: 7, color: '#fff', weight: 2, fillColor: COLORS.est, fillOpacity: 1 }).bindTooltip('estimate'),
        };
        if (r.session) select(r.session);
        sessionPoll = poller(view, pollSession, SESSION_POLL_MS);
        poller(view, pollList, LIST_POLL_MS);
      })
      .catch((e) => report(e, 'tiles'));

    view.update = (next) => {
      st.followNewest = !next.session;
      $('#follow-newest').checked = st.followNewest;
      if (next.session) select(next.session);
      else if (st.list.length) select(newest(st.list).id);
      renderList();
    };
    return view;
  }

  // ---------------------------------------------------------------- start

  function boot() {
    if (!document.body.dataset.tilesLoaded) document.body.dataset.tilesLoaded = '0';
    takeKeyFromUrl();
    $('#auth').addEventListener('submit', onAuthSubmit);
    $('#error-close').addEventListener('click', () => clearError());
    $('#map-select').addEventListener('change', onMapSelect);
    window.addEventListener('hashchange', () => {
      takeKeyFromUrl();
      route();
    });
    route();
  }

  if (document.readyState === 'loading') document.addEventListener('DOMContentLoaded', boot);
  else boot();
})();
