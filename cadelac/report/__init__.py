"""What a roboticist looks at: rollout videos, method figures and a self-contained page.

* :mod:`cadelac.report.render` — MuJoCo videos replaying ``cadelac eval`` logs (meshes from
  :mod:`cadelac.report.scene` and :mod:`cadelac.report.collada`, offscreen OpenGL from
  :mod:`cadelac.report.gl`);
* :mod:`cadelac.report.videos` — which videos an evaluation and a comparison get;
* :mod:`cadelac.report.figures` — the figures ``compare`` draws per scenario;
* :mod:`cadelac.report.html` — a self-contained HTML page, everything embedded in one file;
* :mod:`cadelac.report.page` — what ``compare``'s ``report.html`` holds, in which order.
"""
