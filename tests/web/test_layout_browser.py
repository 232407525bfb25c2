"""Tables fit inside their card, or scroll inside it, at the widths of a laptop (1000 px) and a desktop
(1400 px): the home page's latest runs, the run page's sequence table and a board (headless Chromium, the
page fixture of tests/web/conftest.py)."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.browser

# every table's box against its card's: a table wider than the card must sit in a scroller (its nearest box with
# overflow-x auto or scroll, the card's own at the latest) no wider than the card, and the page must not scroll
OVERFLOWS = """() => [...document.querySelectorAll('section.card table')].flatMap(t => {
  const card = t.closest('section.card').getBoundingClientRect();
  let scroller = t;
  while (!['auto', 'scroll'].includes(getComputedStyle(scroller).overflowX) && !scroller.matches('section.card')) {
    scroller = scroller.parentElement;
  }
  const box = (['auto', 'scroll'].includes(getComputedStyle(scroller).overflowX) ? scroller : t).getBoundingClientRect();
  const out = box.right > card.right + 0.5 || box.left < card.left - 0.5;
  const page = document.documentElement.scrollWidth > window.innerWidth;
  return out || page ? [`${t.id || t.className}: table ${Math.round(t.getBoundingClientRect().width)} px, `
    + `shown ${Math.round(box.width)} px in a card of ${Math.round(card.width)} px (page scrolls: ${page})`] : [];
})"""


@pytest.mark.parametrize("width", [1000, 1400])
def test_tables_fit_or_scroll_inside_their_cards(site, page, artifacts_dir, width):
    page.set_viewport_size({"width": width, "height": 900})
    for name, path in (
        ("home", "/"),
        ("run", f"/runs/{site.runs['A']}"),
        ("runs", "/runs"),
        ("board", "/scenarios/lab?per_sequence=ate_cm"),
    ):
        page.goto(site.url(path))
        assert page.evaluate(OVERFLOWS) == [], f"{name} at {width} px"
    page.goto(site.url("/"))
    page.screenshot(path=artifacts_dir / f"home-{width}.png", full_page=True)
