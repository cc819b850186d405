// Shared by the k6 scripts: the server, the model and one car's four-camera frame set.
import http from 'k6/http';

export const BASE_URL = __ENV.BASE_URL || 'http://127.0.0.1:8080';
export const GRPC_ADDR = __ENV.GRPC_ADDR || '127.0.0.1:50051';
export const MODEL = __ENV.MODEL || 'polygon24';
export const CAMERAS = ['FV', 'MVL', 'MVR', 'RV'];
// open() runs in the init context, relative to this file.
export const JPEG = open('../fixtures/sample_1280x966.jpg', 'b');

export function frameSet() {
  const body = {};
  for (const cam of CAMERAS) {
    body[cam] = http.file(JPEG, `${cam}.jpg`, 'image/jpeg');
  }
  return body;
}
