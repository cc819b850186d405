// Finds the knee: ramps the number of cars (4 cameras × RATE sets/s each) until latency or
// errors break the bounds; read the summary and the per-stage output to see where.
//   k6 run --no-usage-report -e MAX_CARS=8 -e RATE=10 -e BASE_URL=http://127.0.0.1:8080 tests/load/ramp.js
import http from 'k6/http';
import { Rate } from 'k6/metrics';
import { BASE_URL, MODEL, frameSet } from './common.js';

const MAX_CARS = Number(__ENV.MAX_CARS || 8);
const RATE = Number(__ENV.RATE || 10);
const STEP = __ENV.STEP || '20s';
const rejected = new Rate('rejected_429');

const stages = [];
for (let cars = 1; cars <= MAX_CARS; cars++) {
  stages.push({ target: cars * RATE, duration: '5s' }, { target: cars * RATE, duration: STEP });
}

export const options = {
  scenarios: {
    ramp: {
      executor: 'ramping-arrival-rate',
      startRate: RATE,
      timeUnit: '1s',
      preAllocatedVUs: 8,
      maxVUs: MAX_CARS * 16,
      stages,
    },
  },
  summaryTrendStats: ['med', 'p(95)', 'p(99)', 'max'],
};

http.setResponseCallback(http.expectedStatuses(200, 429));

export default function () {
  const r = http.post(`${BASE_URL}/v1/models/${MODEL}/frames`, frameSet());
  rejected.add(r.status === 429);
}
