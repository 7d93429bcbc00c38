// The convergence plots of a job's page (uPlot, loaded as the global uPlot):
// over the progress rows, the share of edges in band, the non-conformity
// mean and median, the vertex and tet counts; and the edge-length and
// quality histograms of the latest statistics.  Each container gets
// data-points = the number of points drawn, which the browser test reads.

const BINS = 20;
const C = { blue: '#1f5fa8', orange: '#c25400', green: '#1d6b32', grey: '#4a4a4a' };

function rowLabel(r) {
    return r ? `stage ${r.stage + 1}, it. ${r.iteration}, ${r.phase}` : '';
}

export class Plots {
    constructor(boxes) {
        this.boxes = boxes;
        this.rows = [];
        this.plots = {};
    }

    width(box) {
        return Math.max(260, box.clientWidth || 300);
    }

    series(name, stroke, scale) {
        return { label: name, stroke, width: 2, scale: scale || 'y', points: { show: true, size: 4 } };
    }

    makeLine(key, series, yLabel) {
        const box = this.boxes[key];
        const rows = () => this.rows;
        const opts = {
            width: this.width(box), height: 200,
            scales: { x: { time: false } },
            series: [{ label: 'row', value: (u, v) => (v == null ? '' : rowLabel(rows()[v - 1])) }, ...series],
            axes: [{ label: 'statistics row', incrs: [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000] },
                   { label: yLabel, size: 60 }],
            legend: { live: true },
        };
        return new uPlot(opts, [[]].concat(series.map(() => [])), box);
    }

    makeBars(key, xLabel, xmax) {
        const box = this.boxes[key];
        const opts = {
            width: this.width(box), height: 200,
            // The histogram's whole range, so the first and last bins show.
            scales: { x: { time: false, range: () => [0, xmax()] } },
            series: [
                { label: xLabel, value: (u, v) => (v == null ? '' : v.toFixed(3)) },
                { label: 'count', fill: 'rgba(31,95,168,0.55)', stroke: C.blue,
                  paths: uPlot.paths.bars({ size: [0.9, 100] }), points: { show: false } },
            ],
            axes: [{ label: xLabel }, { label: 'count', size: 60 }],
        };
        return new uPlot(opts, [[], []], box);
    }

    ensure() {
        if (this.plots.band) return;
        this.plots.band = this.makeLine('band', [this.series('in band', C.blue)], '%');
        this.plots.nc = this.makeLine('nc', [this.series('mean', C.orange), this.series('median', C.blue)], 'non-conformity');
        this.plots.count = this.makeLine('count', [this.series('vertices', C.green), this.series('tets', C.blue)], 'count');
        this.plots.hlen = this.makeBars('hlen', 'metric edge length', () => this.lenMax || 3);
        this.plots.hq = this.makeBars('hq', 'quality', () => 1);
    }

    clear() {
        this.rows = [];
        for (const [k, p] of Object.entries(this.plots)) {
            p.setData(p.data.map(() => []));
            this.boxes[k].dataset.points = '0';
        }
    }

    set(key, data) {
        this.plots[key].setData(data);
        this.boxes[key].dataset.points = String(data[0].length);
    }

    // rows: the items of GET /v1/jobs/ID/progress; latest: the job's stats.
    update(rows, latest) {
        this.ensure();
        this.rows = rows.filter((r) => r && r.edge_length);
        const x = this.rows.map((_, i) => i + 1);
        const pick = (f) => this.rows.map((r) => { const v = f(r); return v == null ? null : v; });
        this.set('band', [x, pick((r) => 100 * r.edge_length.in_band)]);
        this.set('nc', [x, pick((r) => r.nonconformity.mean), pick((r) => r.nonconformity.median)]);
        this.set('count', [x, pick((r) => r.vertices), pick((r) => r.tets)]);
        const st = latest || this.rows[this.rows.length - 1];
        if (st && st.edge_length && st.edge_length.histogram) {
            this.lenMax = st.edge_length.histogram_max;
            const w = this.lenMax / BINS;
            const h = st.edge_length.histogram;
            this.set('hlen', [h.map((_, i) => (i + 0.5) * w), h]);
            const hq = st.quality.histogram;
            this.set('hq', [hq.map((_, i) => (i + 0.5) / BINS), hq]);
        }
    }

    resize() {
        for (const [k, p] of Object.entries(this.plots)) p.setSize({ width: this.width(this.boxes[k]), height: 200 });
    }
}
