// voxtetd dashboard: sign in, the job list, a new job, a job's page.
//
// Everything goes through the same /v1 API as curl does, with the token in
// sessionStorage (this tab only) sent as the bearer header; nothing in
// cookies or URLs.  Views are sections of index.html switched by the hash
// (#/jobs, #/new, #/job/ID).  The job list is polled every 2 s and a job's
// page every 1.5 s, both with If-None-Match: the server answers 304 until
// something changed, and a job's progress rows are fetched only then.  No HTML is built
// from strings: every value goes in through textContent.
import { Plots } from './plots.js';
import { View3D } from './view3d.js';

const TOKEN_KEY = 'voxtet.token';
const FINAL = new Set(['succeeded', 'failed', 'cancelled']);
const $ = (id) => document.getElementById(id);

class ApiError extends Error {
    constructor(status, detail, problem) {
        super(detail);
        this.status = status;
        this.problem = problem;
    }
}

const token = () => sessionStorage.getItem(TOKEN_KEY);

// fetch with the token; a problem+json answer becomes an ApiError.
async function api(path, opts = {}) {
    const headers = new Headers(opts.headers || {});
    headers.set('Authorization', 'Bearer ' + token());
    const res = await fetch(path, { ...opts, headers, cache: 'no-store' });
    if (res.status === 401) {
        signOut('The server no longer accepts this token; sign in again.');
        throw new ApiError(401, 'signed out', null);
    }
    if (!res.ok && res.status !== 304) {
        let problem = null;
        try { problem = await res.json(); } catch (e) { /* not JSON */ }
        throw new ApiError(res.status, (problem && problem.detail) || res.statusText, problem);
    }
    return res;
}

function el(tag, attrs = {}, ...children) {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
        if (k === 'class') e.className = v;
        else if (k === 'text') e.textContent = v;
        else if (k.startsWith('on')) e.addEventListener(k.slice(2), v);
        else e.setAttribute(k, v);
    }
    for (const c of children) e.append(c);
    return e;
}

const fmtPct = (x) => (x == null ? '' : (100 * x).toFixed(1) + ' %');
const fmtInt = (x) => (x == null ? '' : Number(x).toLocaleString('en-US'));

function elapsed(job) {
    if (!job.started) return '';
    const t0 = Date.parse(job.started);
    const t1 = job.finished ? Date.parse(job.finished) : Date.now();
    const s = Math.max(0, (t1 - t0) / 1000);
    return s < 60 ? s.toFixed(1) + ' s' : Math.floor(s / 60) + ' min ' + Math.round(s % 60) + ' s';
}

function phaseText(job) {
    if (!job.phase) return job.status === 'queued' ? 'waiting' : '';
    return `stage ${job.stage + 1}/${Math.max(1, job.nstages)}, iteration ${job.iteration}, ${job.phase}`;
}

function statusBadge(s) {
    return el('span', { class: 'status ' + s, text: s });
}

// ---- sign in ----

function signOut(message) {
    sessionStorage.removeItem(TOKEN_KEY);
    $('signin-error').textContent = message || '';
    location.hash = '#/signin';
    route();
}

async function signIn(ev) {
    ev.preventDefault();
    const t = $('token').value.trim();
    $('signin-error').textContent = '';
    if (!t) return;
    sessionStorage.setItem(TOKEN_KEY, t);
    try {
        const res = await fetch('/v1/jobs?limit=1', { headers: { Authorization: 'Bearer ' + t } });
        if (!res.ok) {
            const p = await res.json().catch(() => null);
            throw new ApiError(res.status, (p && p.detail) || res.statusText, p);
        }
        $('token').value = '';
        location.hash = '#/jobs';
    } catch (e) {
        sessionStorage.removeItem(TOKEN_KEY);
        $('signin-error').textContent = e.message;
    }
}

// ---- the job list ----

// list.etag: the ETag of the list on screen; the poll sends it and gets
// 304 (no body) until a job changes.
const list = { timer: null, etag: null };

async function refreshList() {
    const status = $('filter').value;
    const headers = list.etag ? { 'If-None-Match': list.etag } : {};
    try {
        const res = await api('/v1/jobs?limit=100' + (status ? '&status=' + status : ''), { headers });
        if (status !== $('filter').value) return; // the filter changed meanwhile
        $('jobs-error').textContent = '';
        if (res.status === 200) {
            list.etag = res.headers.get('ETag');
            renderList((await res.json()).items);
        } else {
            // Elapsed times of running jobs move on between changes.
            for (const row of $('jobs-body').rows) row.refreshElapsed && row.refreshElapsed();
        }
    } catch (e) {
        if (e.status !== 401) $('jobs-error').textContent = 'Could not list the jobs: ' + e.message;
    }
}

function actionButtons(job, after) {
    const box = el('div', { class: 'row' });
    if (!FINAL.has(job.status)) {
        box.append(el('button', {
            type: 'button', class: 'secondary small', text: 'Cancel',
            'aria-label': 'Cancel job ' + job.id.slice(0, 8),
            onclick: async (ev) => {
                ev.target.disabled = true;
                try { await api(job.self + '/cancel', { method: 'POST' }); } catch (e) { alertError(e); }
                after();
            },
        }));
    }
    const del = el('button', {
        type: 'button', class: 'danger small', text: 'Delete',
        'aria-label': 'Delete job ' + job.id.slice(0, 8),
    });
    // Two steps instead of a modal dialog: the first press asks.
    del.addEventListener('click', async () => {
        if (del.dataset.armed !== '1') {
            del.dataset.armed = '1';
            del.textContent = 'Confirm delete';
            setTimeout(() => { del.dataset.armed = ''; del.textContent = 'Delete'; }, 4000);
            return;
        }
        del.disabled = true;
        try { await api(job.self, { method: 'DELETE' }); } catch (e) { alertError(e); }
        after(true);
    });
    box.append(del);
    return box;
}

function alertError(e) {
    const target = $('view-job').hidden ? $('jobs-error') : $('job-error');
    if (e.status !== 401) target.textContent = e.message;
}

function renderList(items) {
    const body = $('jobs-body');
    body.replaceChildren();
    body.dataset.filter = $('filter').value; // what the rows on screen are
    $('jobs-empty').hidden = items.length > 0;
    $('jobs-table').hidden = items.length === 0;
    for (const j of items) {
        const st = j.stats || {};
        const el_ = el('td', { text: elapsed(j) });
        const tr = el('tr', { 'data-job': j.id, 'data-status': j.status },
            el('td', {}, el('a', { href: '#/job/' + j.id, text: j.id.slice(0, 8) })),
            el('td', {}, statusBadge(j.status)),
            el('td', {}, el('progress', { max: '1', value: String(j.progress),
                'aria-label': 'Progress ' + Math.round(100 * j.progress) + ' %' })),
            el('td', { text: j.error ? j.error : phaseText(j) }),
            el_,
            el('td', { class: 'num', text: fmtInt(st.tets) }),
            el('td', { class: 'num', text: fmtPct(st.edge_length && st.edge_length.in_band) }),
            el('td', {}, actionButtons(j, () => { list.etag = null; refreshList(); })));
        if (j.status === 'running') tr.refreshElapsed = () => { el_.textContent = elapsed(j); };
        body.append(tr);
    }
}

// ---- a new job ----

const form = { params: null, file: null, volume: null };

async function loadParams() {
    if (form.params) return;
    const res = await api('/v1/params');
    form.params = (await res.json()).items;
    const box = $('params');
    box.replaceChildren();
    for (const p of form.params) {
        const id = 'p-' + p.key;
        const def = Array.isArray(p.default) ? p.default.join(',') : String(p.default);
        let input;
        if (p.type === 'boolean' || p.type === 'enum') {
            input = el('select', { id, name: p.key });
            const opts = p.type === 'boolean' ? ['true', 'false'] : p.enum;
            for (const o of opts) input.append(el('option', { value: o, text: o }));
            input.value = def;
        } else {
            input = el('input', {
                id, name: p.key, type: 'text', inputmode: p.type === 'stages' ? 'text' : 'decimal',
                placeholder: p.type === 'stages' ? 'e.g. 3,5' : 'default ' + def,
            });
        }
        input.setAttribute('aria-describedby', id + '-doc err-' + p.key);
        box.append(el('div', { class: 'param', id: 'row-' + p.key },
            el('label', { for: id, text: p.key }),
            input,
            el('p', { class: 'help', id: id + '-doc', text: p.doc + (p.type === 'stages' ? '' : '; default ' + def) }),
            el('p', { class: 'error', id: 'err-' + p.key, role: 'alert' })));
    }
}

function paramValues() {
    const out = {};
    for (const p of form.params) {
        const v = $('p-' + p.key).value.trim();
        const def = Array.isArray(p.default) ? p.default.join(',') : String(p.default);
        if (v === '' || v === def) continue;
        if (p.type === 'boolean') out[p.key] = v === 'true';
        else if (p.type === 'enum') out[p.key] = v;
        else if (p.type === 'stages') out[p.key] = v.split(',').map((s) => Number(s.trim()));
        else out[p.key] = /^[-+0-9.eE]+$/.test(v) ? Number(v) : v; // the server names a non-number
    }
    return out;
}

function clearFormErrors() {
    for (const e of document.querySelectorAll('#new-form .error')) e.textContent = '';
    for (const e of document.querySelectorAll('#new-form .param.bad')) e.classList.remove('bad');
}

// Puts an API refusal next to the field it names ("params.telm: ...").
function showFormError(e) {
    const m = /^params\.([a-z_]+)/.exec(e.message);
    if (m && $('err-' + m[1])) {
        $('err-' + m[1]).textContent = e.message;
        $('row-' + m[1]).classList.add('bad');
        $('p-' + m[1]).focus();
    } else if (/^outputs/.test(e.message)) {
        $('err-outputs').textContent = e.message;
    } else if (/^volume_id/.test(e.message)) {
        $('err-volume').textContent = e.message;
    } else {
        $('new-error').textContent = e.message;
    }
}

function pickFile(f) {
    form.file = f;
    form.volume = null;
    $('err-volume').textContent = '';
    $('file-info').textContent = f ? `${f.name}, ${fmtInt(f.size)} bytes` : '';
}

async function submitJob(ev) {
    ev.preventDefault();
    clearFormErrors();
    if (!form.file) {
        $('err-volume').textContent = 'Choose or drop a NIfTI file first.';
        return;
    }
    const outputs = [...document.querySelectorAll('input[name=fmt]:checked')].map((c) => c.value);
    $('new-submit').disabled = true;
    try {
        if (!form.volume) {
            $('new-status').textContent = 'Uploading…';
            try {
                const res = await api('/v1/volumes', {
                    method: 'POST', body: form.file,
                    headers: { 'Content-Type': 'application/octet-stream' },
                });
                form.volume = await res.json();
            } catch (e) {
                if (e.status !== 401) $('err-volume').textContent = e.message;
                return;
            }
            $('file-info').textContent += ` — stored as volume ${form.volume.id.slice(0, 8)}, ` +
                form.volume.dims.join(' × ') + ' voxels';
        }
        $('new-status').textContent = 'Starting the job…';
        const res = await api('/v1/jobs', {
            method: 'POST',
            headers: { 'Content-Type': 'application/json', 'Idempotency-Key': crypto.randomUUID() },
            body: JSON.stringify({ volume_id: form.volume.id, params: paramValues(), outputs }),
        });
        const job = await res.json();
        location.hash = '#/job/' + job.id;
    } catch (e) {
        if (e.status !== 401) showFormError(e);
    } finally {
        $('new-submit').disabled = false;
        $('new-status').textContent = '';
    }
}

// ---- a job's page ----

const page = { id: null, etag: null, timer: null, job: null, plots: null, view: null, previewSeq: 0 };

function dlRow(dt, dd) {
    return [el('dt', { text: dt }), el('dd', { text: dd })];
}

function renderJob(job) {
    page.job = job;
    const st = job.stats || {};
    const el_ = st.edge_length || {};
    const nc = st.nonconformity || {};
    const q = st.quality || {};
    $('job-summary').replaceChildren(
        el('dt', { text: 'Status' }), el('dd', {}, statusBadge(job.status)),
        ...dlRow('Phase', phaseText(job) || '—'),
        ...dlRow('Elapsed', elapsed(job) || '—'),
        ...dlRow('Vertices / tets', st.tets != null ? `${fmtInt(st.vertices)} / ${fmtInt(st.tets)}` : '—'),
        ...dlRow('Edges in band', fmtPct(el_.in_band) || '—'),
        ...dlRow('Non-conformity mean / median', nc.mean != null ? `${nc.mean.toFixed(3)} / ${nc.median.toFixed(3)}` : '—'),
        ...dlRow('Quality min / mean', q.mean != null ? `${q.min.toFixed(3)} / ${q.mean.toFixed(3)}` : '—'),
        ...dlRow('Volume', job.volume_id.slice(0, 8)));
    $('job-progress').value = job.progress;
    $('job-error').textContent = job.error ? 'The job failed: ' + job.error : '';
    $('job-cancel').hidden = FINAL.has(job.status);
    const pv = (v) => (Array.isArray(v) ? (v.length ? v.join(', ') : 'none')
        : typeof v === 'number' ? String(Number(v.toPrecision(6))) : String(v));
    $('job-params').replaceChildren(...Object.entries(job.params || {}).flatMap(([k, v]) => dlRow(k, pv(v))));
    const dl = $('job-downloads');
    dl.replaceChildren();
    for (const [name, url] of Object.entries(job.outputs || {}))
        dl.append(el('li', {}, el('button', {
            type: 'button', class: 'secondary small', text: name, onclick: () => download(url, name),
        })));
    if (!dl.children.length) dl.append(el('li', { class: 'muted', text: 'once the job has succeeded' }));
    $('job-views').hidden = job.status !== 'succeeded';
}

// Downloads need the bearer header, so they go through fetch and a blob.
async function download(url, name) {
    try {
        const blob = await (await api(url)).blob();
        const a = el('a', { href: URL.createObjectURL(blob), download: name });
        document.body.append(a);
        a.click();
        a.remove();
        setTimeout(() => URL.revokeObjectURL(a.href), 10000);
    } catch (e) {
        alertError(e);
    }
}

async function pollJob() {
    const id = page.id;
    try {
        const res = await api('/v1/jobs/' + id, page.etag ? { headers: { 'If-None-Match': page.etag } } : {});
        if (id !== page.id) return;
        if (res.status === 200) {
            page.etag = res.headers.get('ETag');
            const job = await res.json();
            const wasSucceeded = page.job && page.job.status === 'succeeded';
            renderJob(job);
            const prog = await (await api('/v1/jobs/' + id + '/progress')).json();
            if (id !== page.id) return;
            page.plots.update(prog.items, job.stats);
            if (job.status === 'succeeded' && !wasSucceeded) {
                loadPreview();
                page.view.load(job.self, $('v3-clip').value, $('v3-at').value);
            }
        }
        if (page.job && FINAL.has(page.job.status)) return;
    } catch (e) {
        if (id !== page.id) return;
        if (e.status === 404) {
            $('job-error').textContent = 'No such job for this token.';
            return;
        }
        alertError(e);
    }
    page.timer = setTimeout(pollJob, 1500);
}

async function loadPreview() {
    const axis = document.querySelector('input[name=axis]:checked').value;
    const at = Number($('at').value).toFixed(2);
    $('at-out').textContent = at;
    const seq = ++page.previewSeq;
    const url = `${page.job.self}/preview.png?axis=${axis}&at=${at}&colour=${$('colour').value}`;
    $('preview-msg').textContent = 'Drawing…';
    try {
        const blob = await (await api(url)).blob();
        // A bitmap drawn on a canvas: no blob: URL for the CSP to allow.
        const bmp = await createImageBitmap(blob);
        if (seq !== page.previewSeq) return;
        const c = $('preview');
        c.width = bmp.width;
        c.height = bmp.height;
        c.getContext('2d').drawImage(bmp, 0, 0);
        c.dataset.loaded = `${axis} ${at}`;
        const names = { z: 'axial', y: 'coronal', x: 'sagittal' };
        $('preview-msg').textContent = `${names[axis]} slice at ${at} of the box`;
    } catch (e) {
        if (seq === page.previewSeq) $('preview-msg').textContent = 'No preview: ' + e.message;
    }
}

function openJob(id) {
    if (page.id === id) return;
    closeJob();
    page.id = id;
    $('job-id').textContent = id;
    $('job-summary').replaceChildren();
    $('job-error').textContent = '';
    $('job-views').hidden = true;
    delete $('preview').dataset.loaded;
    page.plots = page.plots || new Plots({
        band: $('plot-band'), nc: $('plot-nc'), count: $('plot-count'), hlen: $('plot-hlen'), hq: $('plot-hq'),
    });
    page.plots.clear();
    page.view = page.view || new View3D($('view3d'), $('v3-legend'));
    page.view.clear();
    pollJob();
}

function closeJob() {
    clearTimeout(page.timer);
    page.id = null;
    page.etag = null;
    page.job = null;
}

// ---- routing ----

function show(view) {
    for (const s of document.querySelectorAll('main > section')) s.hidden = s.id !== 'view-' + view;
    const signedIn = !!token();
    $('nav').hidden = !signedIn;
    $('signout').hidden = !signedIn;
    $('nav-jobs').toggleAttribute('aria-current', view === 'jobs');
    $('nav-new').toggleAttribute('aria-current', view === 'new');
    if (view === 'jobs') $('nav-jobs').setAttribute('aria-current', 'page');
    if (view === 'new') $('nav-new').setAttribute('aria-current', 'page');
}

function route() {
    clearInterval(list.timer);
    list.timer = null;
    const h = location.hash || '#/jobs';
    if (!token()) {
        closeJob();
        show('signin');
        $('token').focus();
        return;
    }
    const m = /^#\/job\/([0-9a-f-]{36})$/.exec(h);
    if (m) {
        show('job');
        openJob(m[1]);
        return;
    }
    closeJob();
    if (h === '#/new') {
        show('new');
        loadParams().catch((e) => { $('new-error').textContent = 'Could not load the parameters: ' + e.message; });
        return;
    }
    show('jobs');
    list.etag = null;
    refreshList();
    list.timer = setInterval(refreshList, 2000);
}

function init() {
    $('signin-form').addEventListener('submit', signIn);
    $('signout').addEventListener('click', () => signOut(''));
    $('filter').addEventListener('change', () => { list.etag = null; refreshList(); });
    $('new-form').addEventListener('submit', submitJob);
    $('file').addEventListener('change', (ev) => pickFile(ev.target.files[0] || null));
    const drop = $('drop');
    drop.addEventListener('dragover', (ev) => { ev.preventDefault(); drop.classList.add('over'); });
    drop.addEventListener('dragleave', () => drop.classList.remove('over'));
    drop.addEventListener('drop', (ev) => {
        ev.preventDefault();
        drop.classList.remove('over');
        if (ev.dataTransfer.files.length) pickFile(ev.dataTransfer.files[0]);
    });
    $('job-cancel').addEventListener('click', async () => {
        try { await api(page.job.self + '/cancel', { method: 'POST' }); } catch (e) { alertError(e); }
    });
    $('job-delete').addEventListener('click', async (ev) => {
        const b = ev.target;
        if (b.dataset.armed !== '1') {
            b.dataset.armed = '1';
            b.textContent = 'Confirm delete';
            setTimeout(() => { b.dataset.armed = ''; b.textContent = 'Delete'; }, 4000);
            return;
        }
        b.dataset.armed = '';
        b.textContent = 'Delete';
        try {
            await api(page.job.self, { method: 'DELETE' });
            location.hash = '#/jobs';
        } catch (e) { alertError(e); }
    });
    let t = null;
    const later = () => { clearTimeout(t); t = setTimeout(loadPreview, 150); };
    $('at').addEventListener('input', () => { $('at-out').textContent = Number($('at').value).toFixed(2); later(); });
    $('colour').addEventListener('change', later);
    for (const r of document.querySelectorAll('input[name=axis]')) r.addEventListener('change', later);
    const clip = () => {
        $('v3-at').disabled = $('v3-clip').value === 'none';
        if (page.job) page.view.load(page.job.self, $('v3-clip').value, $('v3-at').value);
    };
    $('v3-clip').addEventListener('change', clip);
    $('v3-at').addEventListener('change', clip);
    $('v3-field').addEventListener('change', () => page.view.setField($('v3-field').value));
    window.addEventListener('hashchange', route);
    window.addEventListener('resize', () => { if (page.plots) page.plots.resize(); });
    route();
}

init();
