// N simulated cars, each streaming four-camera frame sets over gRPC StreamFrames at a fixed rate.
//   k6 run --no-usage-report -e CARS=2 -e RATE=10 -e DURATION=30s -e GRPC_ADDR=127.0.0.1:50051 tests/load/grpc.js
import grpc from 'k6/net/grpc';
import encoding from 'k6/encoding';
import { check } from 'k6';
import { Trend, Rate, Counter } from 'k6/metrics';
import { GRPC_ADDR, MODEL, CAMERAS, JPEG } from './common.js';

const CARS = Number(__ENV.CARS || 1);
const RATE = Number(__ENV.RATE || 10);
const SECONDS = Number(__ENV.SECONDS || 30);
const P99_MS = Number(__ENV.P99_MS || 1000);
const latency = new Trend('frame_set_latency', true);
const errors = new Rate('frame_set_errors');
const answered = new Counter('frame_sets_answered');

const client = new grpc.Client();
client.load(['../../proto'], 'fisheyedet/v1/detector.proto');
const IMAGE = encoding.b64encode(JPEG);

export const options = {
  scenarios: { cars: { executor: 'per-vu-iterations', vus: CARS, iterations: 1, maxDuration: `${SECONDS + 60}s` } },
  thresholds: {
    frame_set_latency: [`p(95)<${P99_MS}`, `p(99)<${P99_MS}`],
    frame_set_errors: ['rate<0.01'],
  },
  summaryTrendStats: ['avg', 'min', 'med', 'p(90)', 'p(95)', 'p(99)', 'max'],
};

export default function () {
  client.connect(GRPC_ADDR, { plaintext: true });
  const stream = new grpc.Stream(client, 'fisheyedet.v1.Detector/StreamFrames');
  const sent = {};
  let seq = 0;
  stream.on('data', (r) => {
    const t = sent[r.sequence];
    if (t !== undefined) {
      latency.add(Date.now() - t);
    }
    errors.add(r.error !== undefined && r.error !== null && r.error.code !== '');
    answered.add(1);
  });
  stream.on('error', (e) => {
    errors.add(true);
    console.error(`stream error: ${e.message}`);
  });
  const total = RATE * SECONDS;
  const timer = setInterval(() => {
    if (seq >= total) {
      clearInterval(timer);
      stream.end();
      return;
    }
    sent[seq] = Date.now();
    stream.write({
      model: MODEL,
      sequence: seq,
      frames: CAMERAS.map((camera) => ({ camera, image: IMAGE })),
    });
    seq += 1;
  }, 1000 / RATE);
  stream.on('end', () => {
    client.close();
    check(seq, { 'all sets sent': (n) => n === total });
  });
}
