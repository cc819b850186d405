"""Early refusals as real HTTP/2 clients meet them: curl (the system's) and httpx (h2).

Usage: h2_refusals.py MODE BASE CASES_JSON
  MODE   tls (BASE is https://…, ALPN picks h2; env CA_FILE trusts the server) or h2c
         (prior knowledge, BASE is http://…)
  CASES_JSON  a list of {"name", "path", "bytes", "headers", "status", "code",
         "stall": optional true (hold one chunked upload open meanwhile, so the body
         budget is spent)}

Each case is sent by curl over HTTP/2, httpx over HTTP/2 and httpx over HTTP/1.1. Each must
get the expected status and the JSON error code. Before the fix, curl over HTTP/2 reported
`000` and httpx raised LocalProtocolError. Prints one line per case and client.
"""

import json
import os
import subprocess
import sys
import tempfile
import threading
import time

import httpx

mode, base, cases = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
ca = os.environ.get("CA_FILE")
verify = ca if ca else True
tmp = tempfile.mkdtemp()
failures = []


def body_file(n):
    path = os.path.join(tmp, f"body-{n}")
    if not os.path.exists(path):
        with open(path, "wb") as f:
            f.write(b"\xff\xd8" + bytes(n - 2))  # a JPEG's start, then zeros
    return path


def curl(case):
    out = os.path.join(tmp, "curl-out")
    cmd = ["curl", "-sS", "-o", out, "-w", "%{http_code} %{http_version}", "-X", "POST"]
    cmd += ["--http2"] if mode == "tls" else ["--http2-prior-knowledge"]
    if ca:
        cmd += ["--cacert", ca]
    for k, v in case["headers"].items():
        cmd += ["-H", f"{k}: {v}"]
    cmd += ["-H", "content-type: image/jpeg", "--data-binary", "@" + body_file(case["bytes"])]
    cmd += [base + case["path"]]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    status, version = (p.stdout.split() + ["", ""])[:2]
    code = None
    if os.path.exists(out):
        try:
            code = json.load(open(out))["error"]["code"]
        except (ValueError, KeyError, TypeError):
            code = None
        os.remove(out)
    return status, version, code, p.stderr.strip()


def httpx_send(case, http2):
    headers = dict(case["headers"], **{"content-type": "image/jpeg"})
    data = open(body_file(case["bytes"]), "rb").read()
    with httpx.Client(http2=http2, http1=not http2, verify=verify, timeout=60) as c:
        try:
            r = c.post(base + case["path"], content=data, headers=headers)
        except Exception as e:  # noqa: BLE001 - what the client raised is the finding
            return "000", "", None, f"{type(e).__name__}: {e}"
        try:
            code = r.json()["error"]["code"]
        except (ValueError, KeyError, TypeError):
            code = None
        return str(r.status_code), r.http_version, code, ""


class Stall:
    """One chunked upload held open: it reserves --max-body-bytes of the body budget."""

    def __init__(self, path, headers):
        self.release = threading.Event()
        self.started = threading.Event()
        self.thread = threading.Thread(target=self.run, args=(path, headers), daemon=True)
        self.thread.start()
        if not self.started.wait(10):
            sys.exit("the stalled upload never started")
        time.sleep(0.5)  # its headers reach the server and reserve the budget

    def chunks(self):
        yield b"\xff\xd8" + bytes(1000)
        self.started.set()
        self.release.wait(60)
        yield bytes(10)

    def run(self, path, headers):
        with httpx.Client(http2=True, http1=False, verify=verify, timeout=60) as c:
            try:
                c.post(base + path, content=self.chunks(), headers=headers)
            except Exception:  # noqa: BLE001 - only the budget it holds matters
                pass

    def end(self):
        self.release.set()
        self.thread.join(30)


for case in cases:
    stall = Stall(case["path"], case["headers"]) if case.get("stall") else None
    try:
        results = {
            "curl h2": curl(case),
            "httpx h2": httpx_send(case, True),
            "httpx h1": httpx_send(case, False),
        }
    finally:
        if stall:
            stall.end()
    for client, (status, version, code, err) in results.items():
        want_version = "1.1" if client.endswith("h1") else "2"
        ok = status == str(case["status"]) and code == case["code"] and want_version in version
        line = f"{case['name']} {case['bytes']} B, {client}: {status} {code} (HTTP {version})"
        print(("ok   " if ok else "FAIL ") + line + (f" [{err}]" if err and not ok else ""))
        if not ok:
            failures.append(line)

if failures:
    sys.exit(f"{len(failures)} of {3 * len(cases)} answers were not the expected refusal")
