"""The page at /ui as a person meets it, in Debian's headless Chromium (Selenium + chromedriver).

Usage: ui_browser.py BASE KEY FV MVL MVR RV NOT_IMAGE [SCREENSHOT]
  BASE is the server (http://host:port) with KEY in its --api-keys-file; FV… are the four
  camera frames; NOT_IMAGE a file that is not an image. SCREENSHOT, when given, receives a PNG
  of the page after the four-camera run (the README's picture).

Checks, each against the public API called directly with the same options:
  - without a key the page shows the server's 401 message; with it, the models load;
  - a four-camera set draws four canvases with as many detections as /frames returns, and
    the bird's-eye map; the drawing is not empty: the class colours cover pixels the image
    did not have;
  - one image goes through /detect with the same count, and with tiles 2x2 chosen, as
    /detect?tiles=2x2 (which finds another count on that frame);
  - the Tiles choice "server default" names the model's own default, as /v1/models/NAME says;
  - a file that is not an image shows the server's 422 message.
"""

import io
import os
import sys
import tempfile

import httpx
from PIL import Image
from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import Select, WebDriverWait

base, key = sys.argv[1], sys.argv[2]
frames = dict(zip(["FV", "MVL", "MVR", "RV"], sys.argv[3:7]))
not_image = sys.argv[7]
screenshot = sys.argv[8] if len(sys.argv) > 8 else None
auth = {"authorization": f"Bearer {key}"}
COLOURS = [(0xFF, 0x2D, 0x55), (0x00, 0xE5, 0xFF)]  # app.js: vehicle, pedestrian


def api_counts(model, query):
    files = [(cam, (os.path.basename(p), open(p, "rb").read(), "image/jpeg")) for cam, p in frames.items()]
    r = httpx.post(f"{base}/v1/models/{model}/frames?{query}", files=files, headers=auth, timeout=60)
    r.raise_for_status()
    return {c["camera"]: len(c["detections"]) for c in r.json()["cameras"]}


def coloured(png_or_image):
    img = png_or_image if isinstance(png_or_image, Image.Image) else Image.open(io.BytesIO(png_or_image))
    px = img.convert("RGB").getdata()
    return sum(1 for p in px if any(sum(abs(a - b) for a, b in zip(p, c)) < 30 for c in COLOURS))


opts = webdriver.ChromeOptions()
opts.binary_location = "/usr/bin/chromium"
for flag in ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
             "--disable-quic", "--no-first-run", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--window-size=1400,1500",
             f"--user-data-dir={tempfile.mkdtemp()}"]:
    opts.add_argument(flag)
os.environ["SE_OFFLINE"] = "true"  # Selenium Manager must not try to download a driver
driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)
wait = WebDriverWait(driver, 60)
by_id = lambda i: driver.find_element(By.ID, i)  # noqa: E731


def choose(*paths):
    # A file input with `multiple` adds what send_keys types to what it holds: empty it first.
    driver.execute_script("arguments[0].value = ''", by_id("files"))
    by_id("files").send_keys("\n".join(paths))


def run_and_wait():
    by_id("run").click()
    wait.until(lambda d: by_id("status").get_attribute("data-state") in ("done", "error"))
    return by_id("status").get_attribute("data-state")


try:
    driver.get(base + "/")  # redirects to /ui
    assert driver.current_url.endswith("/ui"), driver.current_url
    wait.until(lambda d: by_id("error").is_displayed())
    text = by_id("error").text
    assert text.startswith("401 unauthenticated:"), text
    print("without a key:", text)

    by_id("key").send_keys(key + "\t")  # the change event
    wait.until(lambda d: by_id("model").get_attribute("data-loaded"))
    model = by_id("model").get_attribute("value")
    assert model, "no model selected"
    assert not by_id("error").is_displayed(), by_id("error").text
    print("model:", model)

    # Four cameras, masks on, the map.
    by_id("masks").click()
    choose(*frames.values())
    assert run_and_wait() == "done", by_id("error").text
    canvases = driver.find_elements(By.CSS_SELECTOR, "canvas.camera")
    drawn = {c.get_attribute("data-camera"): int(c.get_attribute("data-detections")) for c in canvases}
    want = api_counts(model, "score_threshold=0.25&masks=rle")
    assert drawn == want, (drawn, want)
    assert sum(want.values()) > 0, "no detections to draw"
    print("four cameras, detections per camera:", drawn, "=", "/frames:", want)
    bev = by_id("bev")
    assert by_id("map-view").is_displayed()
    assert driver.execute_script("return arguments[0].naturalWidth", bev) > 100
    # The drawing as the screen shows it: class colours over pixels that were not that colour.
    fv = next(c for c in canvases if c.get_attribute("data-camera") == "FV")
    shown = coloured(fv.screenshot_as_png)
    original = coloured(Image.open(frames["FV"]).resize((fv.size["width"], fv.size["height"])))
    assert shown > original + 200, (shown, original)
    print(f"FV canvas on screen: {shown} pixels in class colours (the image alone: {original})")
    if screenshot:
        driver.execute_script("window.scrollTo(0, 0)")
        with open(screenshot, "wb") as f:
            f.write(driver.get_screenshot_as_png())

    # One image: /detect.
    by_id("masks").click()
    choose(frames["FV"])
    assert run_and_wait() == "done", by_id("error").text
    canvases = driver.find_elements(By.CSS_SELECTOR, "canvas.camera")
    assert len(canvases) == 1
    r = httpx.post(f"{base}/v1/models/{model}/detect?score_threshold=0.25", content=open(frames["FV"], "rb").read(),
                   headers=dict(auth, **{"content-type": "image/jpeg"}), timeout=60)
    untiled = r.json()["detections"]
    assert int(canvases[0].get_attribute("data-detections")) == len(untiled)
    print("one image:", canvases[0].get_attribute("data-detections"), "detections, as /detect")

    # The server's default for this model, as its listing says, is what the page names.
    listed = httpx.get(f"{base}/v1/models/{model}", headers=auth, timeout=10).json()["tiles"]
    label = Select(by_id("tiles")).options[0].text
    assert label == f"server default ({listed})", (label, listed)
    print("tiles choice:", label, "as /v1/models says")

    # The same image tiled 2x2: the page asks for what it shows.
    Select(by_id("tiles")).select_by_value("2x2")
    assert run_and_wait() == "done", by_id("error").text
    canvases = driver.find_elements(By.CSS_SELECTOR, "canvas.camera")
    r = httpx.post(f"{base}/v1/models/{model}/detect?score_threshold=0.25&tiles=2x2", content=open(frames["FV"], "rb").read(),
                   headers=dict(auth, **{"content-type": "image/jpeg"}), timeout=60)
    tiled = len(r.json()["detections"])
    assert int(canvases[0].get_attribute("data-detections")) == tiled
    assert tiled != len(untiled), (tiled, len(untiled))
    print("one image, tiles 2x2:", tiled, "detections, as /detect?tiles=2x2 (untiled:", len(untiled), ")")
    Select(by_id("tiles")).select_by_value("")

    # A file that is not an image: the server's message.
    choose(not_image)
    assert run_and_wait() == "error"
    text = by_id("error").text
    assert text.startswith("422 invalid_image:"), text
    print("not an image:", text)
    logs = [e for e in driver.get_log("browser") if e["level"] == "SEVERE" and "/v1/" not in e["message"]]
    assert not logs, logs  # no script errors (failed API calls are expected above)
finally:
    driver.quit()
