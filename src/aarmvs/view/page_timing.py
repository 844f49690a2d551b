"""When a viewer page first draws its points, as the page sees it (for the browser test and the benchmark).

:data:`TIMING_SCRIPT` runs in the page before its own scripts (Playwright's ``add_init_script``). It
wraps WebGL's ``drawArrays``: the first draw of points (``gl.POINTS``) is followed by a one-pixel
``readPixels``, which waits until the browser's renderer (SwiftShader without a GPU) has finished that
draw, so the recorded time is when the points are in the frame, counted from the page's navigation
(``performance.now()``). With ``every_draw`` each later points draw is waited for as well, which gives
the cost of each frame's points (and slows the page down). Main-thread tasks over 50 ms are recorded too.
"""

from __future__ import annotations

from dataclasses import dataclass

_SCRIPT = r"""
(() => {
  const timing = { firstDraw: null, points: [], longTasks: [] };
  window.__aarmvsTiming = timing;
  try {
    new PerformanceObserver((list) => {
      for (const entry of list.getEntries()) timing.longTasks.push([entry.startTime, entry.duration]);
    }).observe({ entryTypes: ["longtask"] });
  } catch (error) {}
  const wrap = (prototype) => {
    if (!prototype) return;
    for (const name of ["drawArrays", "drawElements"]) {
      const draw = prototype[name];
      prototype[name] = function (mode, ...rest) {
        const issued = performance.now();
        const result = draw.call(this, mode, ...rest);
        if (timing.firstDraw === null) timing.firstDraw = issued;
        if (mode === this.POINTS && timing.points.length < 10000) {
          const count = name === "drawArrays" ? rest[1] : rest[0];
          if (timing.points.length === 0 || EVERY_DRAW) {
            this.readPixels(0, 0, 1, 1, this.RGBA, this.UNSIGNED_BYTE, new Uint8Array(4));
          }
          timing.points.push([issued, performance.now(), count]);
        }
        return result;
      };
    }
  };
  wrap(window.WebGLRenderingContext && WebGLRenderingContext.prototype);
  wrap(window.WebGL2RenderingContext && WebGL2RenderingContext.prototype);
})();
"""


def timing_script(every_draw: bool = False) -> str:
    """The script to run in the page before its own (see the module's description)."""
    return _SCRIPT.replace("EVERY_DRAW", "true" if every_draw else "false")


@dataclass(frozen=True)
class PointsDraw:
    """One draw of points: when it was issued and done (seconds from navigation) and how many points."""

    issued: float
    done: float
    count: int


@dataclass(frozen=True)
class PageTiming:
    """What the timing script recorded, in seconds from the page's navigation."""

    first_draw: float | None
    """The page's first WebGL draw of anything (its first frame)."""
    points: list[PointsDraw]
    long_tasks: list[tuple[float, float]]
    """Main-thread tasks over 50 ms: (start, duration)."""

    @property
    def first_points(self) -> PointsDraw | None:
        """The first frame's points, done (None until the page has drawn points)."""
        return self.points[0] if self.points else None


def read_page_timing(page) -> PageTiming:
    """The timing of a Playwright page that runs :func:`timing_script`."""
    raw = page.evaluate("window.__aarmvsTiming")
    if raw is None:
        raise RuntimeError("the page does not run the timing script (add it with page.add_init_script first)")
    first = raw["firstDraw"]
    return PageTiming(None if first is None else first / 1000.0,
                      [PointsDraw(issued / 1000.0, done / 1000.0, int(count)) for issued, done, count in raw["points"]],
                      [(start / 1000.0, duration / 1000.0) for start, duration in raw["longTasks"]])
