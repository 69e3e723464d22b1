"""The learner node: filters the expert's hidden state online and predicts — or performs — its actions.

Start-up: load ``model_path``, or train from ``train_bags`` first (progress in the log) and save to
``model_path``. A missing, corrupted or incompatible model file stops the node with a clear message and
exit code 2, before any topic is touched.

Inputs come from the feature spec stored in the model (or ``feature_spec``): every perception topic and the
command topic, with their message types (``sensor_msgs/LaserScan``, ``geometry_msgs/Twist`` or
``TwistStamped``...), so the node watches and drives a standard robot on ``/scan`` and ``/cmd_vel`` as well as
the vacuum world. Spec topic names are resolved in the node's namespace (``-r __ns:=/robot2`` moves them;
``-r /scan:=/my/scan`` remaps one). Steps are cut by the same :class:`~lfo_learner.data.align.StepAligner`
``lfo eval`` uses, on the same clock (the node clock: sim time with ``use_sim_time``), so replaying a bag
through the node gives ``lfo eval``'s predictions step for step.

``predict`` mode, per step t, as soon as it begins, stamped like the step:

* ``/lfo/predicted/cmd_vel`` (``geometry_msgs/TwistStamped``): the command of the most likely action;
* ``/lfo/predicted/action_probs`` (``lfo_interfaces/ActionDistribution``): p(Y_t | x_t, past) per action;
* ``/lfo/predicted/belief`` (``lfo_interfaces/Belief``): p(C_t = c | x_t, past) (models with a hidden state);

then conditions on the expert's command of step t when the step completes. It resets at each new episode
(``/lfo/episode``). ``/lfo/learner/status`` (``diagnostic_msgs/DiagnosticArray``, every ``status_period``,
stamped on the node clock) reports running accuracy ("no steps yet" before the first), steps, every anomaly
counter and latency. The policy for late, missing, duplicated, out-of-order and unaligned messages, and for
joining mid-episode (``late_join``), is :mod:`lfo_learner.learning.online`'s (all counted, none fatal).

``control`` mode: the learned model drives. It publishes the command of its chosen action
(``control_policy``: argmax, sample or sharpen) on the spec's command topic (so the simulator follows it)
and conditions its belief on that action.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from typing import Sequence

import numpy as np
from rclpy.node import Node

from lfo_learner.learning.closed_loop import Controller
from lfo_learner.learning.control_default import DEFAULT_POLICY, POLICIES, STATE_WEIGHTS
from lfo_learner.learning.online import OnlineStepper, Outcome, Prediction
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.episode import Episode
from lfo_msgs_py.message_types import MessageTypeError, load_message_type
from lfo_msgs_py.node_support import (
    EXIT_OK,
    Param,
    ParameterError,
    StopFlag,
    declare_all,
    now_ns,
    run_node,
    spin_until_stopped,
    wait_acked,
    wall_timer,
)
from lfo_msgs_py.qos import qos_profile

PARAMS: tuple[Param, ...] = (
    Param("model_path", "", "model file to load; with train_bags, where the trained model is saved"),
    Param("train_bags", [""], "bags to train on at start-up (then model_path is written)"),
    Param("model", "lfodbn", "model kind to train (lfodbn, iohmm, bn, bnk, nn, nnk, gru)"),
    Param("states", 0, "hidden states |C| when training (0 = the recommended default)", int_range=(0, 256)),
    Param("cpt_state_weights", "features", "LfODBN's emission rows per hidden state when training: features (the "
          "recommended) or bias (a bias per action, the perception's weights shared by every state: how STR drives "
          "best, lfo experiment closed-loop)", choices=STATE_WEIGHTS),
    Param("feature_spec", "", "feature spec file or name; empty = the one stored in the model"),
    Param("mode", "predict", "predict: publish predictions of the expert; control: drive the vacuum",
          choices=("predict", "control")),
    Param("control_policy", DEFAULT_POLICY[0], "control mode: argmax, sample (from the predicted distribution) or "
          "sharpen (sample from it raised to 1/temperature; the default, chosen on development maps)",
          choices=POLICIES),
    Param("temperature", DEFAULT_POLICY[1], "control_policy sharpen: the temperature (< 1 moves toward argmax)",
          float_range=(0.01, 100.0)),
    Param("perception_qos", "reliable", "QoS of the perception subscriptions: reliable, or sensor_data for "
          "best-effort drivers", choices=("reliable", "sensor_data")),
    Param("min_subscribers", 0, "readers of /lfo/predicted/cmd_vel (a monitor, a recorder...) to wait for before "
          "subscribing to the inputs, so that none of them misses the first predictions", int_range=(0, 100)),
    Param("min_command_subscribers", 0, "control mode: readers of the command topic (the simulator, a recorder...) "
          "to wait for before subscribing to the inputs, so that none of them misses the first commands",
          int_range=(0, 100)),
    Param("min_command_publishers", 0, "predict mode: writers of the command topic (the expert, a player...) "
          "this node's command reader must have matched before it subscribes to the perception (and, on sim "
          "time with unstamped commands, a /clock writer too): a world that starts once its scans are read "
          "then cannot send commands this node misses", int_range=(0, 100)),
    Param("late_join", "adopt", "started mid-episode: adopt it (start at the next step; a spec's history "
          "features, such as the cells covered, then start from there) or wait for the next one",
          choices=("adopt", "wait")),
    Param("seed", 0, "seed of the control-mode sampling", int_range=(0, 2**31 - 1)),
    Param("action_timeout", 2.0, "seconds to wait for a step's action before closing it as missing",
          float_range=(0.01, 3600.0)),
    Param("status_period", 1.0, "seconds between /lfo/learner/status messages", float_range=(0.05, 3600.0)),
)

_MISSING_PERIOD = 0.05  # seconds between checks for a missing action
_EARLY_TICKS = 1000  # control ticks kept while their episode is not announced yet

SUMMARY = "Online LfODBN: filters the hidden state C_t, predicts the expert's action, or drives (control)."


class LearnerNode(Node):
    """Thin rclpy shell over a model's Filter and :class:`OnlineStepper`."""

    def __init__(self, stop: StopFlag) -> None:
        super().__init__("learner")
        self.stop = stop
        self.p = declare_all(self, PARAMS)
        self.model, self.spec, self.info = self._load_or_train()
        self.control = self.p["mode"] == "control"
        # a controller drives with the model's control filter (Model.control_filter), a predictor with all of it
        filt = self.model.control_filter() if self.control else self.model.make_filter()
        # no count-based guessing: under load a flowing command topic can lag its scans by many steps; an action
        # is missing only when the command topic has been silent for action_timeout (_check_missing). The
        # stepper's filter appends the spec's history features, if any (self.stepper.filter)
        self.stepper = OnlineStepper(filt, self.spec, max_queue=None, late_join=self.p["late_join"])
        # the receive time is read per message only where the pairing uses it (a clock read is ~2-9 us)
        self._receive_time = self.stepper.aligner.uses_log_time
        self.controller = Controller(self.p["control_policy"], self.p["temperature"], self.p["seed"])
        self.action_names = list(self.spec.action_names)
        self._commands: dict[tuple[int, bool], object] = {}  # (action, stamped) -> its command message
        self._probs_msg = self._belief_msg = None  # the per-step messages, refilled in place
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TwistStamped

        from lfo_interfaces.msg import ActionDistribution, Belief

        types = {}
        for topic in self.spec.topics:
            try:
                types[topic] = load_message_type(self.spec.topic_type(topic))
            except MessageTypeError as exc:
                raise ParameterError(f"feature spec topic {topic}: {exc}") from None
        action = self.spec.action.topic
        self._types = types
        self.cmd_type = types[action]
        if self.control:
            self.pub_cmd = self.create_publisher(self.cmd_type, C.node_topic(action), qos_profile(C.QOS_STREAM))
        self.pub_pred = self.create_publisher(TwistStamped, C.node_topic(C.TOPIC_PREDICTED_CMD_VEL),
                                              qos_profile(C.TOPIC_PREDICTED_CMD_VEL))
        self.pub_probs = self.create_publisher(ActionDistribution, C.node_topic(C.TOPIC_PREDICTED_ACTION_PROBS),
                                               qos_profile(C.TOPIC_PREDICTED_ACTION_PROBS))
        self.pub_belief = self.create_publisher(Belief, C.node_topic(C.TOPIC_PREDICTED_BELIEF),
                                                qos_profile(C.TOPIC_PREDICTED_BELIEF))
        self.pub_status = self.create_publisher(DiagnosticArray, C.node_topic(C.TOPIC_LEARNER_STATUS),
                                                qos_profile(C.TOPIC_LEARNER_STATUS))
        # Control of a robot whose commands carry no stamp (the robot world's lock-step, a real base): one
        # command per control tick of the sim clock, the latest decision held between steps.
        self.ticked = self.control and self.spec.action.stamp is None
        self._episode: Episode | None = None
        self._held: int | None = None  # the action decided last (ticked control)
        self._decided_upto: int | None = None  # stamp of the last step decided
        self._waiting_tick: int | None = None  # a control tick that waits for its step's decision
        # control ticks that came before their episode's description (topics are not ordered among each other):
        # answered when it arrives, or the simulator would wait for a reply to its first tick in vain
        self._early_ticks: deque[int] = deque(maxlen=_EARLY_TICKS)
        # Receive times on sim time (use_sim_time and a pairing that reads receive times, e.g. the robot world's
        # unstamped /cmd_vel): a message is timed by the newest /clock this node's own reliable /clock
        # subscription has taken, in the order the executor takes the messages. Why not the node clock: rclpy's
        # time source keeps only the newest /clock (best effort, depth 1), so under load it runs ahead of the
        # messages still queued here, and commands were timed steps after their scans (a live run lost its first
        # steps as before_first_action). (The recorder goes further and times by the publish time; rclpy's
        # EventsExecutor cannot hand a callback the message info that needs.)
        self._sim_receive = self._receive_time and bool(self.get_parameter("use_sim_time").value)
        self._sim_now: int | None = None  # the newest /clock taken (sim receive times)
        if self.ticked or self._sim_receive:
            from rosgraph_msgs.msg import Clock

            self._clock_sub = self.create_subscription(Clock, C.TOPIC_CLOCK, self._on_clock,
                                                       qos_profile(C.TOPIC_CLOCK))
        # Inputs are subscribed once min_subscribers readers of the predictions matched: whoever starts the
        # world waits for this node's input subscriptions, so no reader misses the first predictions.
        self._inputs_timer = None
        if self.p["min_subscribers"] > 0 or (self.control and self.p["min_command_subscribers"] > 0):
            self._inputs_timer = wall_timer(self, 0.02, self._subscribe_when_ready)
        else:
            self._subscribe_inputs()
        # housekeeping on the steady clock: it goes on while sim time stands still (use_sim_time)
        wall_timer(self, self.p["status_period"], self._publish_status)
        wall_timer(self, _MISSING_PERIOD, self._check_missing)
        self.latency_us: deque[float] = deque(maxlen=2000)
        self.bad_messages = 0
        self._waiting_since: tuple[int, float] | None = None
        self._last_input = time.monotonic()  # when a command-topic message was last taken in
        self._last_check = time.monotonic()  # when _check_missing last ran (a longer gap: this process stalled)
        self.get_logger().info(
            f"{self.p['mode']} mode, model {self.info.get('kind')} ({self._describe_model()}), "
            f"perception {self.spec.perception_topic}"
        )

    # --- start-up ------------------------------------------------------------------------------------------
    def _load_or_train(self):
        from lfo_learner.data.spec import FeatureSpec
        from lfo_learner.errors import LfoLearnerError
        from lfo_learner.learning.training import check_spec, load_with_spec, train_from_bags

        path = self.p["model_path"]
        bags = [b for b in self.p["train_bags"] if b]
        try:
            if bags:
                spec = FeatureSpec.load(self.p["feature_spec"] or "default")
                config = {"n_states": self.p["states"]} if self.p["states"] else {}
                if self.p["cpt_state_weights"] != "features":
                    if self.p["model"] != "lfodbn":
                        raise ParameterError(f"cpt_state_weights {self.p['cpt_state_weights']} is LfODBN's, "
                                             f"not {self.p['model']}'s")
                    config["cpt_state_weights"] = self.p["cpt_state_weights"]
                last = [-1.0]

                def progress(msg: str, frac: float) -> None:
                    if frac - last[0] >= 0.1 or frac >= 1.0:
                        last[0] = frac
                        self.get_logger().info(f"training {100 * frac:5.1f}%: {msg}")

                self.get_logger().info(f"training {self.p['model']} on {len(bags)} bag(s)")
                train_from_bags(bags, path or None, kind=self.p["model"], config=config, spec=spec,
                                progress=progress)
                if not path:
                    raise ParameterError("train_bags needs model_path (where the trained model is saved)")
            if not path:
                raise ParameterError("set model_path (a model file) or train_bags + model_path")
            model, spec, info = load_with_spec(path)
            if self.p["feature_spec"]:
                given = FeatureSpec.load(self.p["feature_spec"])
                if given.needs_fit or given.needs_selection:
                    # it learns bins from data: the model file holds what was learned (its fitted spec)
                    self.get_logger().info(f"feature_spec {self.p['feature_spec']!r} learns its bins from the "
                                           "data; using the model's fitted spec")
                else:
                    spec = given
                    check_spec(model, spec, path)
            return model, spec, info
        except ParameterError:
            raise
        except (LfoLearnerError, ValueError, OSError) as exc:
            raise ParameterError(f"cannot use the model: {exc}") from None
        except Exception as exc:  # bag errors and the like: still a start-up failure with a message
            raise ParameterError(f"cannot train or load the model: {type(exc).__name__}: {exc}") from None

    def _describe_model(self) -> str:
        n = getattr(self.model, "n_states_", None)
        return f"|C|={n}" if n else "no hidden state"

    def _subscribe_when_ready(self) -> None:
        commands_ready = (not self.control
                          or self.pub_cmd.get_subscription_count() >= self.p["min_command_subscribers"])
        if self.pub_pred.get_subscription_count() >= self.p["min_subscribers"] and commands_ready:
            self.destroy_timer(self._inputs_timer)
            self._inputs_timer = None
            self._subscribe_inputs()

    def _subscribe_inputs(self) -> None:
        """The spec's perception topics, the episodes and (predict mode) the command topic."""
        from std_msgs.msg import String

        action = self.spec.action.topic
        # the spec's episodes topic (its episode features are read from these descriptions), else the contract's
        episodes = self.spec.episode_topic or C.TOPIC_EPISODE
        self.create_subscription(String, C.node_topic(episodes), self._on_episode, qos_profile(C.TOPIC_EPISODE))
        if self.control:
            self._subscribe_perception()
            return
        self._cmd_sub = self.create_subscription(self.cmd_type, C.node_topic(action), self._on_message(action),
                                                 qos_profile(C.QOS_STREAM))
        # A reader takes a writer's messages only once it has matched that writer itself: the writer may see
        # this reader (and start) first. Waiting here keeps a world started by our scan reader from sending
        # commands before our command reader can take them (under load, a live run lost its first 27 steps).
        if self.p["min_command_publishers"] > 0:
            self._perception_timer = wall_timer(self, 0.02, self._subscribe_perception_when_ready)
        else:
            self._subscribe_perception()

    def _subscribe_perception_when_ready(self) -> None:
        # timing commands by our own /clock (_sim_receive) needs every clock from the first one too
        clock_ready = not self._sim_receive or self._clock_sub.get_publisher_count() >= 1
        if clock_ready and self._cmd_sub.get_publisher_count() >= self.p["min_command_publishers"]:
            self.destroy_timer(self._perception_timer)
            self._subscribe_perception()

    def _subscribe_perception(self) -> None:
        perception_qos = self._perception_qos()
        for topic in self.spec.topics:
            if topic != self.spec.action.topic:
                self.create_subscription(self._types[topic], C.node_topic(topic), self._on_message(topic),
                                         perception_qos)

    def _perception_qos(self):
        from rclpy.qos import qos_profile_sensor_data

        if self.p["perception_qos"] == "sensor_data":
            return qos_profile_sensor_data
        return qos_profile(C.QOS_STREAM)

    # --- callbacks -----------------------------------------------------------------------------------------
    def _on_episode(self, msg) -> None:
        try:
            desc = codecs.decode_episode(msg)
        except codecs.CodecError as exc:
            self.bad_messages += 1
            self.get_logger().warning(f"ignoring a malformed episode description: {exc}")
            return
        self._episode = desc
        self._emit(*self.stepper.episode(desc), time.perf_counter())
        early = [t for t in self._early_ticks if t >= desc.start_stamp_ns]
        self._early_ticks.clear()
        for t in early:
            self._on_tick(t)

    def _on_clock(self, msg) -> None:
        """The sim receive time (see ``_sim_receive``) and, in ticked control, the control ticks.

        Ticked control answers each control tick with one command (see the robot world's protocol). A tick that
        is also a perception tick of the episode waits until that step is decided, so the command answers the
        perception of its own tick, as the demonstrator's does; other ticks repeat the held one.
        """
        t = codecs.stamp_to_ns(msg.clock)
        self._sim_now = t
        if self.ticked:
            self._on_tick(t)

    def _on_tick(self, t: int) -> None:
        ep = self._episode
        if ep is None or t >= ep.end_stamp_ns:  # its episode is not announced yet (or this is a closing tick)
            self._early_ticks.append(t)
            return
        rates = (ep.extra.get("rates") or {}) if ep.holds(t) else {}
        tick_hz, cmd_hz = float(rates.get("tick_hz", 0) or 0), float(rates.get("cmd_hz", 0) or 0)
        if not (tick_hz > 0 and cmd_hz > 0):
            return
        k = ep.step_of(t)
        if k % max(int(round(tick_hz / cmd_hz)), 1):
            return
        scan_hz = float(rates.get("scan_hz", 0) or 0)
        perception_tick = scan_hz > 0 and k % max(int(round(tick_hz / scan_hz)), 1) == 0
        if perception_tick and (self._decided_upto is None or self._decided_upto < t):
            self._waiting_tick = t
            return
        self._send_held()

    def _send_held(self) -> None:
        if self._held is None:
            self._held = self._stop_action()
        self.pub_cmd.publish(self._command(self._held, now_ns(self)))

    def _stop_action(self) -> int:
        """The action to hold before the first decision: one named stop/stand, else the first."""
        for i, n in enumerate(self.action_names):
            if n.lower() in ("stop", "stand"):
                return i
        return 0

    def _on_message(self, topic: str):
        """The callback of one spec topic: the message goes to the stepper with its receive time."""

        is_action = topic == self.spec.action.topic

        def callback(msg) -> None:
            t0 = time.perf_counter()
            if is_action:
                self._last_input = time.monotonic()
            else:  # a prediction may follow: it carries the belief only for a reader of the belief topic
                self.stepper.beliefs = self.pub_belief.get_subscription_count() > 0
            try:
                preds, outs = self.stepper.message(topic, self._receive_ns(), msg)
            except Exception as exc:  # a message the spec cannot read must not kill the node
                self.bad_messages += 1
                self.get_logger().warning(f"ignoring a {topic} message: {exc}", throttle_duration_sec=5.0)
                return
            self._emit(preds, outs, t0)

        return callback

    def _receive_ns(self) -> int:
        """A message's receive time, as the pairing reads it: the newest /clock taken (``_sim_receive``; 0
        before the first, as rosbag2 and our recorder do), the node clock, or 0 where the pairing reads none."""
        if self._sim_receive:
            return self._sim_now or 0
        return now_ns(self) if self._receive_time else 0

    def _check_missing(self) -> None:
        waiting = self.stepper.waiting_for
        now = time.monotonic()
        stalled, self._last_check = now - self._last_check > 10 * _MISSING_PERIOD, now
        if stalled:  # this process did not run for a while: what it has not taken in yet is queued, not missing
            self._last_input = now
            self._waiting_since = None
            return
        if waiting is None or self.control:
            self._waiting_since = None
            return
        if self._waiting_since is None or self._waiting_since[0] != waiting:
            self._waiting_since = (waiting, now)
        elif (now - self._waiting_since[1] > self.p["action_timeout"]
              and now - self._last_input > self.p["action_timeout"]):
            # the command topic silent for action_timeout: every step waiting for it is closed on a guess (a
            # command topic that still flows is only behind, e.g. messages queued in this node)
            self.get_logger().warning(f"no action for step stamped {waiting} within {self.p['action_timeout']} s")
            while self.stepper.waiting_for is not None:
                preds, outs = self.stepper.flush_missing()
                self._emit(preds, outs, time.perf_counter())

    # --- outputs -------------------------------------------------------------------------------------------
    def _emit(self, preds: list[Prediction], outs: list[Outcome], t0: float) -> None:
        for pred in preds:
            action = self.controller.choose(pred.probs) if self.control else pred.action
            self.pub_pred.publish(self._command(action, pred.stamp_ns, stamped=True))
            # the distribution and the belief are built only for someone: a volatile topic without a matched
            # reader delivers nothing, and building + serialising the two costs ~25 us per step
            if self.pub_probs.get_subscription_count():
                self._probs_msg = codecs.encode_action_distribution(self.action_names, pred.probs, action,
                                                                    pred.stamp_ns, reuse=self._probs_msg)
                self.pub_probs.publish(self._probs_msg)
            if pred.belief is not None:  # the stepper adds it when the belief topic has a reader
                self._belief_msg = codecs.encode_belief(pred.belief, pred.stamp_ns, reuse=self._belief_msg)
                self.pub_belief.publish(self._belief_msg)
            self.latency_us.append((time.perf_counter() - t0) * 1e6)
            if self.control:
                if self.ticked:  # the command goes out on the control tick (now, if it waits for this step)
                    self._held, self._decided_upto = action, pred.stamp_ns
                    if self._waiting_tick is not None and self._waiting_tick <= pred.stamp_ns:
                        self._waiting_tick = None
                        self._send_held()
                else:
                    self.pub_cmd.publish(self._command(action, pred.stamp_ns))
                preds2, outs2 = self.stepper.action(pred.stamp_ns, action)
                self._emit(preds2, outs2, time.perf_counter())

    def _command(self, action: int, stamp_ns: int, stamped: bool = False):
        """The command message of an action (the spec's inverse map), stamped like its step if it has a header.

        ``stamped``: a ``TwistStamped`` whatever the spec's command type (the /lfo/predicted/cmd_vel topic).
        Built once per action and kept (only the stamp changes): rclpy serialises at publish, so reusing the
        message is safe, and building one costs as much as the whole filter step.
        """
        key = (action, stamped)
        msg = self._commands.get(key)
        if msg is None:
            msg = self._commands[key] = self._build_command(action, stamped)
        if hasattr(msg, "header"):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), codecs.NS)
        return msg

    def _build_command(self, action: int, stamped: bool):
        from geometry_msgs.msg import TwistStamped

        fields = self.spec.command_for(action)
        if stamped and self.cmd_type is not TwistStamped:
            msg = TwistStamped()
            fields = {f"twist.{k}": v for k, v in fields.items()}
        else:
            msg = self.cmd_type()
        for path, value in fields.items():
            _set_field(msg, path, value)
        if hasattr(msg, "header"):
            msg.header.frame_id = C.FRAME_BASE
        return msg

    def _publish_status(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        st = DiagnosticStatus(name="lfo learner", hardware_id=self.get_name())
        c = self.stepper.counts
        anomalies = sum(v for k, v in c.items() if k not in ("steps", "correct", "episodes", "dropped_trailing")) \
            + self.bad_messages
        st.level = DiagnosticStatus.OK if anomalies == 0 else DiagnosticStatus.WARN
        acc = self.stepper.accuracy
        acc_text = "no steps yet" if acc is None else f"accuracy {acc:.1f}%"
        st.message = (f"{self.p['mode']}: {c['steps']} steps, {acc_text}" if not self.control
                      else f"control: {c['steps']} steps")
        lat = np.array(self.latency_us) if self.latency_us else np.zeros(1)
        values = {"mode": self.p["mode"], "accuracy_percent": "no steps yet" if acc is None else f"{acc:.3f}",
                  **{k: str(v) for k, v in c.items()},
                  "bad_messages": str(self.bad_messages), "latency_p50_us": f"{np.percentile(lat, 50):.1f}",
                  "latency_p99_us": f"{np.percentile(lat, 99):.1f}"}
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_status.publish(arr)

    def summary(self) -> str:
        c = self.stepper.counts
        acc = self.stepper.accuracy
        acc_text = "no steps yet" if acc is None else f"accuracy {acc:.2f}%"
        return f"{c['steps']} steps, {acc_text}, counts {c}, bad {self.bad_messages}"


def _set_field(msg, path: str, value) -> None:
    """Set ``a.b.c`` on a message (the spec's command field paths)."""
    *parents, last = path.split(".")
    for name in parents:
        msg = getattr(msg, name)
    setattr(msg, last, type(getattr(msg, last))(value))


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run lfo_learner learner`` and of the venv's ``learner`` script."""

    def body(node: LearnerNode, stop) -> int:
        spin_until_stopped(node, stop)
        node._publish_status()
        node.get_logger().info(f"stopping ({stop.signal_name}): {node.summary()}")
        wait_acked([node.pub_pred, node.pub_probs, node.pub_belief] + ([node.pub_cmd] if node.control else []))
        return EXIT_OK

    return run_node("learner", SUMMARY, PARAMS, args, LearnerNode, body=body)


if __name__ == "__main__":
    sys.exit(main())
