// The 3D view of a job's mesh: the boundary triangles of GET
// /v1/jobs/ID/surface.bin (the layout is in api/ui.h), or of the part on
// one side of a clip plane, flat-shaded and coloured per triangle by the
// quality or the non-conformity of the tet behind it.  Drag to rotate,
// wheel to zoom; with the canvas focused, the arrow keys rotate and +/-
// zoom.  Drawn on demand (after a change), not in a loop.
import * as THREE from './three.min.js';

// Red (bad) to blue (good), as the core's previews (core/preview.c).
function ramp(t, out, i) {
    t = Math.min(1, Math.max(0, t));
    out[i] = 1 - t;
    out[i + 1] = 0.3 + 0.4 * (1 - Math.abs(2 * t - 1));
    out[i + 2] = t;
}

function parse(buf) {
    const dv = new DataView(buf);
    const magic = String.fromCharCode(...new Uint8Array(buf, 0, 4));
    if (magic !== 'VTS1') throw new Error('not a surface file');
    const nv = dv.getUint32(4, true), ntri = dv.getUint32(8, true);
    const s = {
        nv, ntri, nt: dv.getUint32(12, true), nkept: dv.getUint32(16, true),
        box: [dv.getFloat32(20, true), dv.getFloat32(24, true), dv.getFloat32(28, true)],
    };
    let off = 32;
    s.xyz = new Float32Array(buf, off, 3 * nv); off += 12 * nv;
    s.tri = new Uint32Array(buf, off, 3 * ntri); off += 12 * ntri;
    s.quality = new Float32Array(buf, off, ntri); off += 4 * ntri;
    s.nonconf = new Float32Array(buf, off, ntri);
    return s;
}

function median(a) {
    const f = Array.from(a).filter(Number.isFinite).sort((x, y) => x - y);
    return f.length ? f[f.length >> 1] : 0;
}

export class View3D {
    constructor(canvas, legend) {
        this.canvas = canvas;
        this.legend = legend;
        this.field = 'quality';
        this.surface = null;
        this.seq = 0;
        try {
            this.renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
        } catch (e) {
            this.renderer = null;
            legend.textContent = 'The 3D view needs WebGL, which this browser does not offer.';
            return;
        }
        this.renderer.setPixelRatio(window.devicePixelRatio || 1);
        this.scene = new THREE.Scene();
        this.scene.background = new THREE.Color(0x20262e);
        this.scene.add(new THREE.AmbientLight(0xffffff, 0.55));
        this.light = new THREE.DirectionalLight(0xffffff, 1.6);
        this.scene.add(this.light);
        this.camera = new THREE.PerspectiveCamera(35, 1, 0.01, 1e5);
        this.camera.up.set(0, 0, 1); // z up, as the scanner's axial slices; before the controls read it
        this.controls = new THREE.OrbitControls(this.camera, canvas);
        this.controls.addEventListener('change', () => this.draw());
        canvas.addEventListener('keydown', (ev) => this.key(ev));
        this.mesh = null;
        // The canvas is laid out only once the job has succeeded (its card
        // is hidden before): follow its size rather than the window's.
        new ResizeObserver(() => this.resize()).observe(canvas);
        this.resize();
    }

    key(ev) {
        const step = Math.PI / 18;
        const c = this.controls;
        const rot = { ArrowLeft: [step, 0], ArrowRight: [-step, 0], ArrowUp: [0, step], ArrowDown: [0, -step] }[ev.key];
        if (rot) {
            // Orbit the camera about the target, as a drag would.
            const off = this.camera.position.clone().sub(c.target);
            off.applyAxisAngle(new THREE.Vector3(0, 1, 0), rot[0]);
            const side = new THREE.Vector3().crossVectors(this.camera.up, off).normalize();
            off.applyAxisAngle(side, rot[1]);
            this.camera.position.copy(c.target).add(off);
        } else if (ev.key === '+' || ev.key === '-') {
            const off = this.camera.position.clone().sub(c.target).multiplyScalar(ev.key === '+' ? 0.85 : 1.18);
            this.camera.position.copy(c.target).add(off);
        } else {
            return;
        }
        ev.preventDefault();
        c.update();
        this.draw();
    }

    resize() {
        if (!this.renderer) return;
        const w = this.canvas.clientWidth || 480, h = this.canvas.clientHeight || 420;
        this.renderer.setSize(w, h, false);
        this.camera.aspect = w / h;
        this.camera.updateProjectionMatrix();
        this.draw();
    }

    clear() {
        this.seq++;
        this.surface = null;
        if (this.mesh) {
            this.scene.remove(this.mesh);
            this.mesh.geometry.dispose();
            this.mesh = null;
        }
        delete this.canvas.dataset.triangles;
        this.legend.textContent = '';
        this.framed = false;
        this.draw();
    }

    async load(jobUrl, clip = 'none', at = 0.5) {
        if (!this.renderer) return;
        const seq = ++this.seq;
        const q = clip === 'none' ? 'clip=none' : `clip=${clip}&at=${Number(at).toFixed(2)}`;
        try {
            const res = await fetch(`${jobUrl}/surface.bin?${q}`, {
                headers: { Authorization: 'Bearer ' + sessionStorage.getItem('voxtet.token') },
            });
            if (!res.ok) throw new Error((await res.json().catch(() => ({}))).detail || res.statusText);
            const s = parse(await res.arrayBuffer());
            if (seq !== this.seq) return;
            this.surface = s;
            this.build();
        } catch (e) {
            if (seq === this.seq) this.legend.textContent = 'No 3D view: ' + e.message;
        }
    }

    setField(f) {
        this.field = f;
        if (this.surface) this.build();
    }

    build() {
        const s = this.surface;
        const pos = new Float32Array(9 * s.ntri), col = new Float32Array(9 * s.ntri);
        const vals = this.field === 'quality' ? s.quality : s.nonconf;
        const ncRef = this.field === 'quality' ? 1 : Math.max(1e-6, 2 * median(vals));
        for (let i = 0; i < s.ntri; i++) {
            const v = vals[i];
            const t = this.field === 'quality' ? v : (Number.isFinite(v) ? 1 - v / ncRef : 0);
            for (let k = 0; k < 3; k++) {
                const p = s.tri[3 * i + k];
                pos.set(s.xyz.subarray(3 * p, 3 * p + 3), 9 * i + 3 * k);
                ramp(t, col, 9 * i + 3 * k);
            }
        }
        const g = new THREE.BufferGeometry();
        g.setAttribute('position', new THREE.BufferAttribute(pos, 3));
        g.setAttribute('color', new THREE.BufferAttribute(col, 3));
        g.computeVertexNormals();
        if (this.mesh) {
            this.mesh.geometry.dispose();
            this.mesh.geometry = g;
        } else {
            const mat = new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide });
            this.mesh = new THREE.Mesh(g, mat);
            this.scene.add(this.mesh);
        }
        if (!this.framed) this.frame(s.box);
        this.canvas.dataset.triangles = String(s.ntri);
        this.legend.textContent = (this.field === 'quality'
            ? 'Quality of the tet behind each face: red 0 (flat) to blue 1 (regular). '
            : `Non-conformity of the tet behind each face: blue 0 (fits the metric) to red ≥ ${ncRef.toFixed(2)} (twice the median). `) +
            `${s.ntri.toLocaleString('en-US')} faces of ${s.nkept.toLocaleString('en-US')} of ${s.nt.toLocaleString('en-US')} tets.`;
        this.draw();
    }

    frame(box) {
        const c = new THREE.Vector3(box[0] / 2, box[1] / 2, box[2] / 2);
        const r = Math.hypot(box[0], box[1], box[2]) / 2;
        this.controls.target.copy(c);
        this.camera.position.set(c.x + 1.6 * r, c.y - 2.2 * r, c.z + 1.4 * r);
        this.camera.near = r / 100;
        this.camera.far = r * 100;
        this.camera.updateProjectionMatrix();
        this.controls.update();
        this.framed = true;
    }

    draw() {
        if (!this.renderer) return;
        this.light.position.copy(this.camera.position);
        this.renderer.render(this.scene, this.camera);
    }
}
