"""Streaming a run to Rerun: batched series on `step`, `sim_time` and `clock`, events, the schedule.

Entity layout (every path under the recording root):

- ``states/<name>/plant`` and ``states/<name>/reference``: x (the FMU's true state) and x_ref;
- with measurements (``estimated``): ``states/<name>/estimate``, the state estimate the loop worked
  from (``outputs/<name>/estimate``: the output map at it), and ``states/<name>/measured`` and
  ``outputs/<name>/measured``, the instruments' samples at the steps they were taken;
- ``inputs/<name>/plant`` and ``inputs/<name>/reference``: u and u_ref;
- ``pwa/piece``: the active PWA piece; ``schedule/slot`` and ``schedule/product``: the slot and
  the product index being made (both as step-interpolated scalars);
- ``controller/solve_time_us``: the inner loop's solver time;
- ``events``: a text log with levels (reschedules, disturbances, market events, operator commands);
- ``schedule/plan``: the current schedule as a Markdown document;
- ``prediction/states/<name>/x``, ``prediction/states/<name>/reference`` and
  ``prediction/inputs/<name>/u``: at every N-th control step (N the MPC's horizon) the MPC's
  predicted states and planned inputs over its horizon and the plan's reference there, logged at
  the future times they are for, so that the windows tile the time axis and a live viewer draws
  them ahead of the cursor; ``prediction/made_at`` holds, for every point, the step it was made at.

With the plan's economics (runs of both loops), also:

- ``states/<name>/band_low`` and ``band_high``: the quality band of the slot's product;
- ``schedule/producing`` (1 where the plan calls the step production) and ``schedule/cycle``;
- ``production/<product>/on_spec`` and ``production/<product>/planned``: the amount the plant
  made in band so far in the cycle against the plan's; ``delivery/<product>/on_spec`` and
  ``delivery/<product>/planned``: the same as shares of the cycle's demand (products with a
  demand), the view a person reads first; with measurements also ``production/<product>/believed`` and
  ``delivery/<product>/believed``, the loop's own account (from its estimate, revised when a late
  result arrives: a drop is material found off spec);
- ``run/economics``: the economics and bands as a JSON document (``orchestrator inspect``
  recomputes the realized figures from it and the series).

Every recording ends with the document ``run/closed`` (JSON: the number of steps sent), written
by :meth:`RunRecorder.close`; a recording without it was cut short (see :mod:`viz.inspect`).

Every series is logged for the control step that ends at its time: x(t_k), and the slot,
product and production flag of the step [t_k-1, t_k); on three timelines: ``step``, ``sim_time``
(a duration) and ``clock`` (a timestamp from the run's `clock_start`, as a trend display reads it).

Series are buffered and sent with ``send_columns`` in batches (about 0.4 us a row at the default
batch instead of ~85 us a ``log`` call); a blueprint is sent with the recording so the viewer opens on a useful
layout.  Viz is a sink: nothing here changes a result.
"""

from __future__ import annotations

import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from common.signals import signals_deferred

__all__ = ["RunRecorder", "LiveSink", "SECONDS_PER_HOUR", "DEFAULT_CLOCK_START", "APPLICATION_ID", "CLOSING_DOCUMENT"]

SECONDS_PER_HOUR = 3600.0
#: The clock time of a run's start when its scenario names none: 2000-01-01 00:00 UTC (seconds since the epoch), so
#: that the ``clock`` timeline reads the hours of the run as a time of day.
DEFAULT_CLOCK_START = 946684800.0
#: The Rerun application id of every run recording.
APPLICATION_ID = "cstr-orchestrator"
#: The document a recording ends with: ``{"steps": N}``.
CLOSING_DOCUMENT = "run/closed"

#: One colour per product (its on-spec line thick, its planned line thin in the same colour).
PRODUCT_COLORS = ([31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189], [140, 86, 75],
                  [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207])


@dataclass(frozen=True)
class LiveSink:
    """Where a recording streams besides its file: a spawned viewer, a running one, or a gRPC server of its own."""

    kind: str
    """``"spawn"``, ``"connect"`` or ``"serve"``."""
    url: str = ""
    """connect: the viewer's address, e.g. ``rerun+http://127.0.0.1:9876/proxy``."""
    host: str = "127.0.0.1"
    """serve: the address to bind."""
    port: int = 0
    """serve: the port."""

    def __post_init__(self):
        if self.kind not in ("spawn", "connect", "serve"):
            raise ValueError(f"LiveSink.kind: expected 'spawn', 'connect' or 'serve', got {self.kind!r}")


class RunRecorder:
    """Records one run to a ``.rrd`` file (written to a temporary file, renamed on close).

    Parameters
    ----------
    path : path
        The recording to write.
    state_names, input_names : sequence of str
        Names of x and u (entity names).
    product_names : sequence of str
        Names of the products by index (``schedule/product`` holds the index); stored in the
        recording as the document ``schedule/products``, one name a line.
    batch : int
        Steps buffered before they are sent: Rerun's cost per ``send_columns`` call is mostly
        fixed, so larger batches cost less a step (docs/architecture.md, "Recording cost").
    economics : dict, optional
        The plan's economics (:meth:`solvers.scheduling.PlanEconomics.to_dict`): adds the band,
        production flag and cumulative amount series (see the module docstring).
    output_names : sequence of str
        The quality outputs the grades bound (``outputs/NAME/plant``, ``reference`` and, with the plan,
        ``band_low``/``band_high``).
    live : LiveSink, optional
        Where the run streams besides the file.
    duration_h : float, optional
        The hours the run will last, when known: the views' time axis spans them from the first
        message (a live viewer sees the whole cycle's axis fill in).
    clock_start : float
        The run's start on the ``clock`` timeline (seconds since the epoch, UTC).
    estimated : bool
        The loop worked from a state estimate: ``states/NAME/estimate`` per step (``x_hat`` of
        :meth:`log_steps`) and the instruments' samples at their times (:meth:`log_samples`).
    """

    def __init__(self, path, *, state_names, input_names, product_names=(),
                 batch: int = 8192, live: LiveSink | None = None, economics: dict | None = None,
                 duration_h: float | None = None, output_names=(), clock_start: float = DEFAULT_CLOCK_START,
                 estimated: bool = False):
        import rerun as rr

        self.path = Path(path)
        self.state_names = list(state_names)
        self.input_names = list(input_names)
        self.output_names = list(output_names)
        self.batch = int(batch)
        self.clock_start = float(clock_start)
        self.estimated = bool(estimated)
        handle, temporary = tempfile.mkstemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".partial")
        os.close(handle)
        self._temporary = Path(temporary)
        self.rec = rr.RecordingStream(APPLICATION_ID)
        self._sinks(live)
        nx, nu = len(self.state_names), len(self.input_names)
        self._columns = {"x": slice(0, nx), "x_ref": slice(nx, 2 * nx), "u": slice(2 * nx, 2 * nx + nu),
                         "u_ref": slice(2 * nx + nu, 2 * nx + 2 * nu)}
        base = 2 * nx + 2 * nu
        self._row_parts = (*(self._columns[key] for key in ("x", "x_ref", "u", "u_ref")), base)
        self._scalar_columns = {"pwa/piece": base, "schedule/slot": base + 1, "schedule/product": base + 2,
                                "controller/solve_time_us": base + 3}
        self.product_names = list(product_names)
        self._plan = economics is not None
        self._demand = (np.asarray(economics["demand_rate"], float) * economics["cycle_time"] if self._plan
                        else np.zeros(0))
        width = base + 4
        if self._plan:
            P = len(self.product_names)
            self._scalar_columns.update({"schedule/producing": width, "schedule/cycle": width + 1})
            self._columns.update({"band_low": slice(width + 2, width + 2 + nx),
                                  "band_high": slice(width + 2 + nx, width + 2 + 2 * nx),
                                  "on_spec": slice(width + 2 + 2 * nx, width + 2 + 2 * nx + P),
                                  "planned": slice(width + 2 + 2 * nx + P, width + 2 + 2 * nx + 2 * P)})
            width += 2 + 2 * nx + 2 * P
            if self.estimated:  # what the loop believed it made (its account, revised by late results)
                self._columns["believed"] = slice(width, width + P)
                width += P
        ny = len(self.output_names)
        if ny:  # the quality outputs the FMU computed, the plan's reference of them and the band, after the rest
            for key in ("y", "y_ref", "y_band_low", "y_band_high")[: 4 if self._plan else 2]:
                self._columns[key] = slice(width, width + ny)
                width += ny
        if self.estimated:
            self._columns["x_hat"] = slice(width, width + nx)
            width += nx
            if ny:
                self._columns["y_hat"] = slice(width, width + ny)
                width += ny
        self._samples: list[tuple[int, int, float, float]] = []
        """Instruments' samples waiting to be sent: (state or n_x + output index, step, hours, value)."""
        self._buffer = np.empty((self.batch, width))
        self._steps = np.empty(self.batch, dtype=np.int64)
        self._times = np.empty(self.batch)
        self._count = 0
        self._sent = 0
        self._closed = False
        self.live_error: str | None = None
        """Why the live sink was dropped (None: it was not, or there was none)."""
        self._last_time: float | None = None
        self._last_lane: dict[str, float] = {}
        self._predictions: list[tuple] = []  # (step, h, x, u, x_ref) waiting to be sent with the rows
        self._declare_series()
        if product_names:
            self.rec.log("schedule/products", rr.TextDocument("\n".join(product_names)), static=True)
        if economics is not None:
            self.log_economics(economics)
        self.rec.send_blueprint(self.blueprint(duration_h))  # a live viewer sees the whole run's axis from the start

    def _sinks(self, live: LiveSink | None) -> None:
        """The file, plus the live sink."""
        import rerun as rr

        if live is None:
            self.rec.save(str(self._temporary))
            return
        sinks = [rr.FileSink(str(self._temporary))]
        if live.kind == "spawn":
            rr.spawn(connect=False, recording=self.rec)
            sinks.append(rr.GrpcSink())
        elif live.kind == "connect":
            sinks.append(rr.GrpcSink(live.url))
        else:
            sinks.append(rr.GrpcServerSink(bind_ip=live.host.strip("[]") or "127.0.0.1", port=live.port))
        self.rec.set_sinks(*sinks)

    # ------------------------------------------------------------------ layout

    def _declare_series(self) -> None:
        import rerun as rr

        for group, names in (("states", self.state_names), ("inputs", self.input_names),
                             ("outputs", self.output_names)):
            for name in names:
                self.rec.log(f"{group}/{name}/plant", rr.SeriesLines(names=[f"{name}"]), static=True)
                self.rec.log(f"{group}/{name}/reference", rr.SeriesLines(names=[f"{name} reference"]), static=True)
        if self.estimated:
            for group, names in (("states", self.state_names), ("outputs", self.output_names)):
                for name in names:
                    self.rec.log(f"{group}/{name}/estimate", rr.SeriesLines(
                        names=[f"{name} estimate"], colors=[[31, 158, 137]], widths=[1.5]), static=True)
                    self.rec.log(f"{group}/{name}/measured", rr.SeriesPoints(
                        names=[f"{name} measured"], colors=[[90, 90, 90]], marker_sizes=[1.5]), static=True)
        for path, label in (("pwa/piece", "PWA piece"), ("schedule/slot", "slot"), ("schedule/product", "product"),
                            ("controller/solve_time_us", "solve time (us)")):
            self.rec.log(path, rr.SeriesLines(names=[label]), static=True)
        ahead = [230, 120, 0]
        for group, names, kind in (("states", self.state_names, "x"), ("inputs", self.input_names, "u")):
            for name in names:
                self.rec.log(f"prediction/{group}/{name}/{kind}", rr.SeriesLines(
                    names=[f"{name} predicted by the MPC"], colors=[ahead], widths=[1.2]), static=True)
        for name in self.state_names:
            self.rec.log(f"prediction/states/{name}/reference", rr.SeriesLines(
                names=[f"{name} reference ahead"], colors=[[245, 190, 120]], widths=[0.8]), static=True)
        if not self._plan:
            return
        grey = [150, 150, 150]
        for group, names in (("states", self.state_names), ("outputs", self.output_names)):
            for name in names:
                for side in ("low", "high"):
                    self.rec.log(f"{group}/{name}/band_{side}", rr.SeriesLines(names=[f"{name} band ({side})"],
                                                                               colors=[grey], widths=[1.0]),
                                 static=True)
        for path, label in (("schedule/producing", "producing"), ("schedule/cycle", "cycle")):
            self.rec.log(path, rr.SeriesLines(names=[label]), static=True)
        for p, name in enumerate(self.product_names):
            color = PRODUCT_COLORS[p % len(PRODUCT_COLORS)]
            for group in ("production", "delivery")[: 2 if self._demand[p] > 0 else 1]:
                self.rec.log(f"{group}/{name}/on_spec",
                             rr.SeriesLines(names=[f"{name} on spec (plant)"], colors=[color],
                                                                       widths=[2.5]), static=True)
                self.rec.log(f"{group}/{name}/planned", rr.SeriesLines(names=[f"{name} planned"], colors=[color],
                                                                       widths=[0.8]), static=True)
                if self.estimated:  # the product's colour, lightened
                    self.rec.log(f"{group}/{name}/believed", rr.SeriesLines(
                        names=[f"{name} believed (the loop's account)"], colors=[[(c + 255) // 2 for c in color]],
                        widths=[1.5]), static=True)

    def blueprint(self, duration_h: float | None = None):
        """Viewer layout: states with their references and bands, inputs, amounts, piece and slot, events, plan.

        Every time-series view shows all the data (not a window around the time cursor), and with
        `duration_h` (sent again when the recording closes) its x axis spans the whole run; the
        time panel opens on ``clock``, the time of day as a plant's trend display reads it
        (``sim_time`` and ``step`` are there too).
        """
        import rerun.blueprint as rrb

        whole = [rrb.VisibleTimeRange(timeline, start=rrb.TimeRangeBoundary.infinite(),
                                      end=rrb.TimeRangeBoundary.infinite()) for timeline in ("clock", "sim_time")]
        axis = None
        if duration_h is not None:
            axis = rrb.TimeAxis(view_range=rrb.TimeRange(
                start=rrb.TimeRangeBoundary.absolute(seconds=self.clock_start),
                end=rrb.TimeRangeBoundary.absolute(seconds=self.clock_start + duration_h * SECONDS_PER_HOUR)))

        def series(origin, name, **kwargs):
            return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=whole, axis_x=axis, **kwargs)

        seen = ", estimate, samples" if self.estimated else ""
        states = [series(f"/states/{n}", f"{n}: plant{seen}, reference{', band' if self._plan else ''}, MPC prediction",
                         contents=["$origin/**", f"/prediction/states/{n}/**"]) for n in self.state_names]
        inputs = [series(f"/inputs/{n}", f"{n}: plant, reference, MPC plan",
                         contents=["$origin/**", f"/prediction/inputs/{n}/**"])
                  for n in self.input_names]
        outputs = [series(f"/outputs/{n}", f"{n} (quality output): plant{seen}, reference"
                                           f"{', band' if self._plan else ''}") for n in self.output_names]
        def delivery(name, *kinds):
            paths = [f"/delivery/{p}/{kind}" for p, d in zip(self.product_names, self._demand) if d > 0
                     for kind in kinds]
            return series("/delivery", name, axis_y=rrb.ScalarAxis(range=(0.0, 1.2)),
                          plot_legend=rrb.Corner2D.RightBottom, contents=paths)

        amounts = [delivery("share of the cycle's demand made on spec (plant) and planned", "on_spec", "planned")]
        if self.estimated:  # what the loop believed it made beside what the plant made
            amounts.insert(0, delivery("made on spec: the loop's account (revised by late results) and the plant",
                                       "on_spec", "believed"))
        amounts = amounts if self._plan else []
        return rrb.Blueprint(
            rrb.Horizontal(
                rrb.Vertical(*outputs, *states, *inputs,
                             rrb.StateTimelineView(origin="/lanes", name="PWA piece and product", time_ranges=whole,
                                                   time_view=axis),
                             series("/schedule", "slot and product", contents=["/schedule/slot", "/schedule/product"])),
                rrb.Vertical(*amounts, rrb.TextLogView(origin="/events", name="events"),
                             rrb.TextDocumentView(origin="/schedule/plan", name="schedule"),
                             series("/controller", "controller"), series("/pwa", "PWA piece")),
                column_shares=[3, 2],
            ),
            rrb.TimePanel(timeline="clock"),
            collapse_panels=True,
        )

    # ------------------------------------------------------------------ logging

    def log_step(self, step: int, time_h: float, x, x_ref, u, u_ref, *, piece: int, slot: int = 0,
                 product: int = 0, solve_time_s: float = 0.0, producing: bool = False, cycle: int = 0,
                 band=None, amounts=None) -> None:
        """Buffer one control step: :meth:`log_steps` with one row.

        With the plan's economics: `band` is (low, high) per state, `amounts` the cumulative
        (on-spec, planned) amount per product, shape (2, P).
        """
        plan = {}
        if self._plan:
            low, high = band
            plan = {"producing": [producing], "cycle": [cycle], "band": (np.atleast_2d(low), np.atleast_2d(high)),
                    "amounts": np.asarray(amounts, float)[None]}
        self.log_steps(np.array([step]), np.array([time_h], float), np.atleast_2d(x), np.atleast_2d(x_ref),
                       np.atleast_2d(u), np.atleast_2d(u_ref), piece=[piece], slot=[slot], product=[product],
                       solve_time_s=[solve_time_s], **plan)

    def log_steps(self, steps, time_h, x, x_ref, u, u_ref, *, piece, slot, product, solve_time_s,
                  producing=None, cycle=None, band=None, amounts=None, y=None, y_ref=None, y_band=None,
                  x_hat=None, y_hat=None) -> None:
        """Buffer a block of control steps, one row (or entry) per step (sent in batches).

        Parameters
        ----------
        steps, time_h : array_like
            Step numbers and times (h), shape (n,).
        x, x_ref, u, u_ref : array_like
            States, their references, inputs and theirs, shape (n, n_x) or (n, n_u).
        piece, slot, product, solve_time_s : array_like
            Per step: the PWA piece, the schedule's slot (1-based), the product index, the
            controller's solve time (s).
        producing, cycle, band, amounts : array_like, optional
            With the plan's economics (required then): whether the plan calls the step
            production, the cycle, the band (low, high), each (n, n_x), and the cumulative
            (on-spec, planned) amounts per product, shape (n, 2, P); with ``estimated`` (on-spec, planned,
            believed), shape (n, 3, P), the last the loop's own account.
        y, y_ref, y_band : array_like, optional
            With quality outputs (required then): the outputs the FMU computed, their reference and (with the
            plan's economics) their band (low, high), each (n, n_y).
        x_hat : array_like, optional
            With ``estimated`` (required then): the state estimate the controller worked from, (n, n_x).
        y_hat : array_like, optional
            With ``estimated`` and quality outputs: the outputs the model maps the estimate to, (n, n_y) (NaN: none).
        """
        x_part, x_ref_part, u_part, u_ref_part, base = self._row_parts
        columns = [(x_part, x), (x_ref_part, x_ref), (u_part, u), (u_ref_part, u_ref), (base, piece),
                   (base + 1, slot), (base + 2, product), (base + 3, np.asarray(solve_time_s, float) * 1e6)]
        if self._plan:
            if amounts is None or band is None or producing is None or cycle is None:
                raise ValueError("log_steps: a recording with the plan's economics needs producing, cycle, band "
                                 "and amounts")
            amounts = np.asarray(amounts, float)
            columns += [(base + 4, producing), (base + 5, cycle), (self._columns["band_low"], band[0]),
                        (self._columns["band_high"], band[1]), (self._columns["on_spec"], amounts[:, 0]),
                        (self._columns["planned"], amounts[:, 1])]
            if self.estimated:
                if amounts.shape[1] != 3:
                    raise ValueError("log_steps: an estimated loop's amounts are (on-spec, planned, believed)")
                columns.append((self._columns["believed"], amounts[:, 2]))
        if self.output_names:
            if y is None or y_ref is None or (self._plan and y_band is None):
                raise ValueError("log_steps: a recording with quality outputs needs y, y_ref (and y_band)")
            columns += [(self._columns["y"], y), (self._columns["y_ref"], y_ref)]
            if self._plan:
                columns += [(self._columns["y_band_low"], y_band[0]), (self._columns["y_band_high"], y_band[1])]
        if self.estimated:
            if x_hat is None:
                raise ValueError("log_steps: a recording of an estimated loop needs x_hat")
            columns.append((self._columns["x_hat"], x_hat))
            if self.output_names:
                columns.append((self._columns["y_hat"], np.full((len(steps), len(self.output_names)), np.nan)
                                if y_hat is None else y_hat))
        columns = [(column, np.asarray(values)) for column, values in columns]
        done, total = 0, len(steps)
        while done < total:
            i = self._count
            take = min(self.batch - i, total - done)
            rows, block = slice(i, i + take), slice(done, done + take)
            for column, values in columns:
                self._buffer[rows, column] = values[block]
            self._steps[rows] = steps[block]
            self._times[rows] = time_h[block]
            self._last_time = float(time_h[done + take - 1])
            self._count = i + take
            done += take
            if self._count == self.batch:
                self.flush()

    def log_samples(self, samples, sample_time: float) -> None:
        """Instruments' samples, each (what was read: a state's index, or n_x + a quality output's; step taken,
        value), drawn at the time they were taken (sent with the next batch of steps)."""
        self._samples.extend((int(i), int(k), k * sample_time, float(v)) for i, k, v in samples)

    def log_prediction(self, step: int, sample_time: float, x, u, x_ref) -> None:
        """Buffer the MPC's prediction made at control step `step` (sent with the rows).

        Parameters
        ----------
        step : int
            The step it was made at (at t_k = step h): its points are for steps step + 1 ... step + N.
        sample_time : float
            h (hours).
        x, u, x_ref : array_like
            Predicted states x_1..x_N, planned inputs u_0..u_N-1 (each logged, as every input is,
            at the end of its step) and the reference there, shape (N, n_x) or (N, n_u), the same N every call.
        """
        self._predictions.append((step, sample_time, x, u, x_ref))  # sent (copied into columns) at the flush

    def log_event(self, time_h: float, text: str, level: str = "INFO") -> None:
        """An event (reschedule, disturbance, market event) on the sim_time timeline.

        The buffered steps are not sent first: Rerun orders by the timeline, not by the file
        (a send costs about 2 ms, a tenth of a cycle's loop when every event forced one).
        """
        import rerun as rr

        self._set_time(time_h)
        self.rec.log("events", rr.TextLog(text, level=level))

    def log_economics(self, economics: dict, time_h: float | None = None) -> None:
        """The plan's economics and bands as a JSON document (static, or at a market event's time)."""
        import json

        import rerun as rr

        document = rr.TextDocument(json.dumps(economics), media_type=rr.MediaType.TEXT)
        if time_h is None:
            self.rec.log("run/economics", document, static=True)
        else:
            self.flush()
            self._set_time(time_h)
            self.rec.log("run/economics", document)

    def log_schedule(self, markdown: str, time_h: float | None = None) -> None:
        """The schedule as a Markdown document (static, or at a time when it is replaced)."""
        import rerun as rr

        document = rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN)
        if time_h is None:
            self.rec.log("schedule/plan", document, static=True)
        else:
            self._set_time(time_h)
            self.rec.log("schedule/plan", document)

    def flush(self) -> None:
        """Send the buffered steps as columns, as one piece: Ctrl-C or SIGTERM arriving meanwhile is
        delivered after it (an interrupted batch would be sent again on close, some series twice).

        The Python handlers are deferred, not the signals masked: a signal sent to the process
        may be taken by any thread (Rerun's own among them), and Python then runs its handler in
        the main thread wherever that is, so a mask on the main thread alone does not hold it off.
        """
        if not self._count and not self._predictions and not self._samples:
            return
        with signals_deferred():
            if self._count:
                self._send_batch()
            self._send_predictions()
            self._send_samples()

    def _send_batch(self) -> None:
        n = self._count
        import rerun as rr

        # copies: Rerun may read the arrays after this returns, and the buffers are reused
        indexes = self._indexes(self._steps[:n].copy(), self._times[:n])
        data = self._buffer[:n]
        paths = []
        for group, names, plant, reference in (("states", self.state_names, "x", "x_ref"),
                                               ("inputs", self.input_names, "u", "u_ref")):
            for i, name in enumerate(names):
                paths.append((f"{group}/{name}/plant", data[:, self._columns[plant].start + i]))
                paths.append((f"{group}/{name}/reference", data[:, self._columns[reference].start + i]))
        paths.extend((path, data[:, column]) for path, column in self._scalar_columns.items())
        if self.estimated:
            paths.extend((f"states/{name}/estimate", data[:, self._columns["x_hat"].start + i])
                         for i, name in enumerate(self.state_names))
            paths.extend((f"outputs/{name}/estimate", data[:, self._columns["y_hat"].start + i])
                         for i, name in enumerate(self.output_names))
        for i, name in enumerate(self.output_names):
            for kind, key in (("plant", "y"), ("reference", "y_ref"), ("band_low", "y_band_low"),
                              ("band_high", "y_band_high"))[: 4 if self._plan else 2]:
                paths.append((f"outputs/{name}/{kind}", data[:, self._columns[key].start + i]))
        if self._plan:
            for i, name in enumerate(self.state_names):
                paths.append((f"states/{name}/band_low", data[:, self._columns["band_low"].start + i]))
                paths.append((f"states/{name}/band_high", data[:, self._columns["band_high"].start + i]))
            for i, name in enumerate(self.product_names):
                for kind in ("on_spec", "planned", "believed")[: 3 if self.estimated else 2]:
                    amount = data[:, self._columns[kind].start + i]
                    paths.append((f"production/{name}/{kind}", amount))
                    if self._demand[i] > 0:
                        paths.append((f"delivery/{name}/{kind}", amount / self._demand[i]))
        for path, values in paths:
            self.rec.send_columns(path, indexes=indexes, columns=rr.Scalars.columns(scalars=values.copy()))
        self._send_lanes(data)
        self._sent += n
        self._count = 0

    def _send_predictions(self) -> None:
        """The buffered predictions as columns on `step` and `sim_time` (their future steps)."""
        if not self._predictions:
            return
        import rerun as rr

        step, h, x, u, x_ref = zip(*self._predictions)
        self._predictions = []
        x, u, x_ref = np.vstack(x), np.vstack(u), np.vstack(x_ref)
        N = len(x) // len(step)  # every window has the horizon's N points
        made = np.repeat(np.asarray(step, dtype=np.int64), N)
        steps = made + 1 + np.tile(np.arange(N), len(step))
        hours = steps * np.repeat(np.asarray(h, dtype=float), N)
        indexes = self._indexes(steps, hours)
        paths = [("prediction/made_at", made.astype(float))]
        paths += [(f"prediction/states/{n}/x", x[:, i]) for i, n in enumerate(self.state_names)]
        paths += [(f"prediction/states/{n}/reference", x_ref[:, i]) for i, n in enumerate(self.state_names)]
        paths += [(f"prediction/inputs/{n}/u", u[:, i]) for i, n in enumerate(self.input_names)]
        for path, values in paths:
            self.rec.send_columns(path, indexes=indexes,
                                  columns=rr.Scalars.columns(scalars=np.ascontiguousarray(values)))

    def _send_samples(self) -> None:
        """The buffered samples, per measured state, at the steps they were taken."""
        if not self._samples:
            return
        import rerun as rr

        state, steps, hours, values = (np.asarray(column) for column in zip(*self._samples))
        self._samples = []
        nx = len(self.state_names)
        for i in np.unique(state):
            mine = state == i
            entity = f"states/{self.state_names[i]}" if i < nx else f"outputs/{self.output_names[i - nx]}"
            self.rec.send_columns(f"{entity}/measured",
                                  indexes=self._indexes(steps[mine].astype(np.int64), hours[mine].astype(float)),
                                  columns=rr.Scalars.columns(scalars=values[mine].astype(float)))

    def _send_lanes(self, data: np.ndarray) -> None:
        """The active PWA piece and the product as state lanes, sent only where they change."""
        import rerun as rr

        for path, column, label in (("lanes/pwa_piece", self._scalar_columns["pwa/piece"], self._piece_label),
                                    ("lanes/product", self._scalar_columns["schedule/product"], self._product_label)):
            values = data[:, column]
            previous = self._last_lane.get(path)
            changed = np.flatnonzero(np.r_[previous is None or values[0] != previous, values[1:] != values[:-1]])
            if changed.size:
                self._last_lane[path] = values[-1]
                self.rec.send_columns(path, indexes=self._indexes(self._steps[changed].copy(), self._times[changed]),
                                      columns=rr.StateChange.columns(state=[label(v) for v in values[changed]]))

    def _indexes(self, steps: np.ndarray, hours: np.ndarray) -> list:
        """The three timelines of rows at `steps` and `hours`: the step index, simulated time, and clock time."""
        import rerun as rr

        return [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("sim_time", duration=hours * SECONDS_PER_HOUR),
                rr.TimeColumn("clock", timestamp=self.clock_start + hours * SECONDS_PER_HOUR)]

    def _set_time(self, time_h: float) -> None:
        """The time of the next logged message: simulated hours, and the clock."""
        self.rec.set_time("sim_time", duration=time_h * SECONDS_PER_HOUR)
        self.rec.set_time("clock", timestamp=self.clock_start + time_h * SECONDS_PER_HOUR)

    def _piece_label(self, value: float) -> str:
        return f"piece {int(value)}"

    def _product_label(self, value: float) -> str:
        index = int(value)
        return self.product_names[index] if 0 <= index < len(self.product_names) else str(index)

    def close(self) -> Path:
        """Flush, finish the file and move it into place; returns the recording's path."""
        if self._closed:
            return self.path
        import json

        import rerun as rr

        self.flush()
        if self._last_time is not None:
            self.rec.send_blueprint(self.blueprint(self._last_time))
        self.rec.log(CLOSING_DOCUMENT, rr.TextDocument(json.dumps({"steps": self._sent})), static=True)
        try:
            self.rec.flush()
        except RuntimeError as error:  # a live viewer that cannot be reached: the file sink still completes
            self.live_error = " ".join(str(error).split())
            print(f"warning: live viewer sink dropped ({self.live_error}); the recording file is complete",
                  file=sys.stderr)
        self.rec.disconnect()
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(self._temporary, 0o666 & ~mask)  # an ordinary file's mode, not mkstemp's 0600
        os.replace(self._temporary, self.path)
        self._closed = True
        return self.path

    def discard(self) -> None:
        """Drop the recording unfinished: the temporary file is removed and whatever was at the path stays."""
        if self._closed:
            return
        self.rec.disconnect()
        self._temporary.unlink(missing_ok=True)
        self._closed = True

    def __enter__(self) -> "RunRecorder":
        return self

    def __exit__(self, exc_type, exc, traceback) -> None:
        """Close it; a block left by an error before any step was logged (a run refused: its input checked too
        late to be refused before the recording opened) discards it instead, leaving the file at the path as it
        was."""
        if exc_type is not None and not self._sent and not self._count:
            self.discard()
        else:
            self.close()


