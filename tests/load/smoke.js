// CI smoke test: a few seconds of two cars over REST against a running server. Its thresholds
// only catch breakage (errors, wrong answers), not performance.
//   k6 run --no-usage-report -e BASE_URL=http://127.0.0.1:8080 tests/load/smoke.js
import http from 'k6/http';
import { check } from 'k6';
import { BASE_URL, MODEL, frameSet } from './common.js';

export const options = {
  vus: 2,
  duration: __ENV.DURATION || '5s',
  thresholds: {
    http_req_failed: ['rate<0.01'],
    checks: ['rate>0.99'],
  },
};

export function setup() {
  const ready = http.get(`${BASE_URL}/health/ready`);
  if (ready.status !== 200) {
    throw new Error(`server not ready: ${ready.status} ${ready.body}`);
  }
}

export default function () {
  const r = http.post(`${BASE_URL}/v1/models/${MODEL}/frames`, frameSet());
  check(r, {
    'status 200': (res) => res.status === 200,
    'four cameras answered': (res) => res.status === 200 && res.json('cameras').length === 4,
    'detections are lists': (res) => res.status === 200 && res.json('cameras').every((c) => Array.isArray(c.detections)),
  });
}
