// N simulated cars, each posting four-camera frame sets at a fixed rate over REST.
//   k6 run --no-usage-report -e CARS=2 -e RATE=10 -e DURATION=30s -e BASE_URL=http://127.0.0.1:8080 tests/load/rest.js
// RATE is frame sets per second per car; P99_MS the latency bound the thresholds hold; MASKS
// (none, rle, polygon) asks for instance masks.
import http from 'k6/http';
import { check } from 'k6';
import { Rate, Counter } from 'k6/metrics';
import { BASE_URL, MODEL, frameSet } from './common.js';

const CARS = Number(__ENV.CARS || 1);
const RATE = Number(__ENV.RATE || 10);
const P99_MS = Number(__ENV.P99_MS || 1000);
const rejected = new Rate('rejected_429');
const sets = new Counter('frame_sets_ok');

export const options = {
  scenarios: {
    cars: {
      executor: 'constant-arrival-rate',
      rate: CARS * RATE,
      timeUnit: '1s',
      duration: __ENV.DURATION || '30s',
      preAllocatedVUs: Math.max(4, CARS * 4),
      maxVUs: Math.max(16, CARS * 16),
    },
  },
  thresholds: {
    'http_req_duration{expected_response:true}': [`p(95)<${P99_MS}`, `p(99)<${P99_MS}`],
    http_req_failed: ['rate<0.01'],
  },
  summaryTrendStats: ['avg', 'min', 'med', 'p(90)', 'p(95)', 'p(99)', 'max'],
};

// 429 is back-pressure, not failure: count it separately.
http.setResponseCallback(http.expectedStatuses(200, 429));

export default function () {
  const q = __ENV.MASKS ? `?masks=${__ENV.MASKS}` : '';
  const r = http.post(`${BASE_URL}/v1/models/${MODEL}/frames${q}`, frameSet());
  rejected.add(r.status === 429);
  if (r.status === 200) {
    sets.add(1);
  }
  check(r, { 'answered 200 or 429': (res) => res.status === 200 || res.status === 429 });
}
