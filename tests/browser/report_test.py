"""The `milsd detect --format html` report in a real browser (headless Chromium through
Selenium): the page loads from the file with no network, shows every segment at the
slider's start, hides more of them as the slider moves up, shows ground truth beside the
prediction, and renders (a screenshot is taken).

Usage: python3 tests/browser/report_test.py MILSD_BINARY OUT_DIR
"""

import os
import subprocess
import sys

from selenium import webdriver
from selenium.webdriver.chrome.options import Options
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By

HERE = os.path.dirname(os.path.abspath(__file__))
SHARED = os.path.join(HERE, "..", "..", "..", "shared", "data")


def build_report(milsd, out_dir):
    york = os.path.join(SHARED, "york-urban")
    images = [os.path.join(york, "images", "P1020171.jpg"), os.path.join(SHARED, "photos", "home.jpg")]
    report = os.path.join(out_dir, "report.html")
    subprocess.run(
        [milsd, "detect", *images, "--format", "html", "--gt", os.path.join(york, "manhattan.json"),
         "--out", report, "--force"],
        check=True,
    )
    return report


def browser():
    options = Options()
    for flag in ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--window-size=1400,1000"]:
        options.add_argument(flag)
    options.binary_location = "/usr/bin/chromium"
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)


def set_slider(driver, value):
    """Move the slider as a user does: the value changes and an input event fires."""
    driver.execute_script(
        "const s=document.getElementById('threshold'); s.value=arguments[0];"
        "s.dispatchEvent(new Event('input'));",
        str(value),
    )


def shown(driver):
    """Segments the page says it shows, and those the browser actually displays."""
    said = int(driver.find_element(By.ID, "visible-count").text)
    # The rendered style, not Selenium's is_displayed(): a horizontal line has a box of
    # zero height, which it counts as hidden.
    displayed = driver.execute_script(
        "return [...document.querySelectorAll('line.seg')]"
        ".filter(l => getComputedStyle(l).display !== 'none').length;"
    )
    return said, displayed


def main():
    milsd, out_dir = sys.argv[1], sys.argv[2]
    os.makedirs(out_dir, exist_ok=True)
    report = build_report(milsd, out_dir)
    driver = browser()
    try:
        driver.get("file://" + os.path.abspath(report))
        total = int(driver.find_element(By.ID, "total-count").text)
        scores = [float(l.get_attribute("data-score")) for l in driver.find_elements(By.CSS_SELECTOR, "line.seg")]
        assert len(scores) == total > 0, (len(scores), total)
        assert len(driver.find_elements(By.CSS_SELECTOR, "line.gt")) > 0, "no ground truth drawn"
        counts = []
        for t in [0.0, 0.25, 0.5, 0.75]:
            set_slider(driver, t)
            said, displayed = shown(driver)
            want = sum(1 for s in scores if s >= t)
            assert said == displayed == want, (t, said, displayed, want)
            counts.append(said)
        assert counts[0] == total and counts == sorted(counts, reverse=True) and counts[0] > counts[-1], counts
        shot = os.path.join(out_dir, "report.png")
        driver.save_screenshot(shot)
        assert os.path.getsize(shot) > 10_000, "empty screenshot"
        print(f"report: {total} segments; shown at 0 / 0.25 / 0.5 / 0.75: {counts}; screenshot {shot}")
    finally:
        driver.quit()


if __name__ == "__main__":
    main()
