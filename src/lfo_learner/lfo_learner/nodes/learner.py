"""The learner node: filters the expert's hidden state online and predicts — or performs — its actions.

Start-up: load ``model_path``, or train from ``train_bags`` first (progress in the log) and save to
``model_path``. A missing, corrupted or incompatible model file stops the node with a clear message and
exit code 2, before any topic is touched.

``predict`` mode, per step t: on ``/lfo/scan`` it publishes, stamped like the scan,

* ``/lfo/predicted/cmd_vel`` (``geometry_msgs/TwistStamped``): the most likely action;
* ``/lfo/predicted/action_probs`` (``diagnostic_msgs/DiagnosticStatus``): key = action name, value = p;
* ``/lfo/predicted/belief`` (``diagnostic_msgs/DiagnosticStatus``): key = ``c0``, ``c1``..., value =
  p(C_t = c | x_t, o_<t) (models with a hidden state only);

then conditions on the expert's ``/lfo/cmd_vel`` of step t when it arrives. It resets at each
``/lfo/episode``. ``/lfo/learner/status`` (``diagnostic_msgs/DiagnosticArray``, every ``status_period``)
reports running accuracy, steps, every anomaly counter and latency. The pairing/ordering policy for late,
missing, duplicated and out-of-order messages is :mod:`lfo_learner.learning.online`'s (all counted, none fatal).

``control`` mode: the learned model drives. It publishes its chosen action on ``/lfo/cmd_vel`` (so the
simulator follows it) and conditions its belief on that action.

Topic names are the contract's; remap them with ``--ros-args -r /lfo/scan:=/my/scan`` as for any node.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from typing import Sequence

import numpy as np
from rclpy.node import Node

from lfo_learner.learning.online import OnlineStepper, Outcome, Prediction
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.message_types import MessageTypeError, load_message_type
from lfo_msgs_py.node_support import (
    EXIT_OK,
    Param,
    ParameterError,
    StopFlag,
    declare_all,
    run_node,
    spin_until_stopped,
    wait_acked,
)
from lfo_msgs_py.qos import qos_profile

PARAMS: tuple[Param, ...] = (
    Param("model_path", "", "model file to load; with train_bags, where the trained model is saved"),
    Param("train_bags", [""], "bags to train on at start-up (then model_path is written)"),
    Param("model", "lfodbn", "model kind to train (lfodbn, iohmm, bn, bnk, nn, nnk, gru)"),
    Param("states", 0, "hidden states |C| when training (0 = the recommended default)", int_range=(0, 256)),
    Param("feature_spec", "", "feature spec file or name; empty = the one stored in the model"),
    Param("mode", "predict", "predict: publish predictions of the expert; control: drive the vacuum",
          choices=("predict", "control")),
    Param("control_policy", "sample", "control mode: sample from the predicted distribution, or argmax",
          choices=("sample", "argmax")),
    Param("seed", 0, "seed of the control-mode sampling", int_range=(0, 2**31 - 1)),
    Param("action_timeout", 2.0, "seconds to wait for a step's action before closing it as missing",
          float_range=(0.01, 3600.0)),
    Param("status_period", 1.0, "seconds between /lfo/learner/status messages", float_range=(0.05, 3600.0)),
)

SUMMARY = "Online LfODBN: filters the hidden state C_t, predicts the expert's action, or drives (control)."


class LearnerNode(Node):
    """Thin rclpy shell over a model's Filter and :class:`OnlineStepper`."""

    def __init__(self, stop: StopFlag) -> None:
        super().__init__("learner")
        self.stop = stop
        self.p = declare_all(self, PARAMS)
        self.model, self.spec, self.info = self._load_or_train()
        self.filter = self.model.make_filter()
        self.stepper = OnlineStepper(self.filter)
        self.control = self.p["mode"] == "control"
        self.rng = np.random.default_rng(self.p["seed"])
        self.action_names = list(self.spec.action_names)
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from geometry_msgs.msg import TwistStamped
        from std_msgs.msg import String

        try:
            perception_type = load_message_type(self.spec.perception_type)
        except MessageTypeError as exc:
            raise ParameterError(f"feature spec perception: {exc}") from None
        self.create_subscription(perception_type, self.spec.perception_topic, self._on_scan, qos_profile(C.QOS_STREAM))
        self.create_subscription(String, C.TOPIC_EPISODE, self._on_episode, qos_profile(C.TOPIC_EPISODE))
        if self.control:
            self.pub_cmd = self.create_publisher(TwistStamped, C.TOPIC_CMD_VEL, qos_profile(C.TOPIC_CMD_VEL))
        else:
            self.create_subscription(TwistStamped, self.spec.action.topic, self._on_cmd, qos_profile(C.QOS_STREAM))
        self.pub_pred = self.create_publisher(TwistStamped, C.TOPIC_PREDICTED_CMD_VEL,
                                              qos_profile(C.TOPIC_PREDICTED_CMD_VEL))
        self.pub_probs = self.create_publisher(DiagnosticStatus, C.TOPIC_PREDICTED_ACTION_PROBS,
                                               qos_profile(C.TOPIC_PREDICTED_ACTION_PROBS))
        self.pub_belief = self.create_publisher(DiagnosticStatus, C.TOPIC_PREDICTED_BELIEF,
                                                qos_profile(C.TOPIC_PREDICTED_BELIEF))
        self.pub_status = self.create_publisher(DiagnosticArray, C.TOPIC_LEARNER_STATUS,
                                                qos_profile(C.TOPIC_LEARNER_STATUS))
        self.create_timer(self.p["status_period"], self._publish_status)
        self.create_timer(0.05, self._check_missing)
        self.latency_us: deque[float] = deque(maxlen=2000)
        self.bad_messages = 0
        self._waiting_since: tuple[int, float] | None = None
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
                spec = FeatureSpec.load(self.p["feature_spec"])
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

    # --- callbacks -----------------------------------------------------------------------------------------
    def _on_episode(self, msg) -> None:
        try:
            desc = codecs.decode_episode(msg)
        except codecs.CodecError as exc:
            self.bad_messages += 1
            self.get_logger().warning(f"ignoring a malformed episode description: {exc}")
            return
        self.stepper.episode(desc.start_stamp_ns, desc.end_stamp_ns, desc.id)

    def _on_scan(self, msg) -> None:
        t0 = time.perf_counter()
        try:
            stamp = self.spec.perception_stamp_ns(msg)
            x = np.asarray(self.spec.features_from_msg(msg), dtype=np.int64)
        except Exception as exc:  # a message the spec cannot read must not kill the node
            self.bad_messages += 1
            self.get_logger().warning(f"ignoring a perception message: {exc}", throttle_duration_sec=5.0)
            return
        preds, outs = self.stepper.scan(stamp, x)
        self._emit(preds, outs, t0)

    def _on_cmd(self, msg) -> None:
        try:
            stamp = self.spec.action_stamp_ns(msg)
            y = self.spec.action_from_msg(msg)
        except Exception as exc:
            self.bad_messages += 1
            self.get_logger().warning(f"ignoring an action message: {exc}", throttle_duration_sec=5.0)
            return
        preds, outs = self.stepper.action(stamp, y)
        self._emit(preds, outs, time.perf_counter())

    def _check_missing(self) -> None:
        waiting = self.stepper.waiting_for
        if waiting is None or self.control:
            self._waiting_since = None
            return
        now = time.monotonic()
        if self._waiting_since is None or self._waiting_since[0] != waiting:
            self._waiting_since = (waiting, now)
        elif now - self._waiting_since[1] > self.p["action_timeout"]:
            self.get_logger().warning(f"no action for step stamped {waiting} within {self.p['action_timeout']} s")
            preds, outs = self.stepper.flush_missing()
            self._emit(preds, outs, time.perf_counter())

    # --- outputs -------------------------------------------------------------------------------------------
    def _emit(self, preds: list[Prediction], outs: list[Outcome], t0: float) -> None:
        for pred in preds:
            action = pred.action
            if self.control and self.p["control_policy"] == "sample":
                action = int(self.rng.choice(len(pred.probs), p=pred.probs / pred.probs.sum()))
            self.pub_pred.publish(codecs.encode_action(action, pred.stamp_ns))
            name = self.action_names[action] if action < len(self.action_names) else str(action)
            self.pub_probs.publish(codecs.encode_distribution("action_probs", self.action_names, pred.probs,
                                                              pred.stamp_ns, message=name))
            if pred.belief is not None:
                labels = [f"c{i}" for i in range(len(pred.belief))]
                top = int(np.argmax(pred.belief))
                self.pub_belief.publish(codecs.encode_distribution("belief", labels, pred.belief, pred.stamp_ns,
                                                                   message=f"c{top}"))
            if self.control:
                self.pub_cmd.publish(codecs.encode_action(action, pred.stamp_ns))
                self.latency_us.append((time.perf_counter() - t0) * 1e6)
                preds2, outs2 = self.stepper.action(pred.stamp_ns, action)
                self._emit(preds2, outs2, time.perf_counter())
            else:
                self.latency_us.append((time.perf_counter() - t0) * 1e6)

    def _publish_status(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

        st = DiagnosticStatus(name="lfo learner", hardware_id=self.get_name())
        c = self.stepper.counts
        anomalies = sum(v for k, v in c.items() if k not in ("steps", "correct", "episodes")) + self.bad_messages
        st.level = DiagnosticStatus.OK if anomalies == 0 else DiagnosticStatus.WARN
        acc = self.stepper.accuracy
        st.message = (f"{self.p['mode']}: {c['steps']} steps, accuracy {acc:.1f}%" if not self.control
                      else f"control: {c['steps']} steps")
        lat = np.array(self.latency_us) if self.latency_us else np.zeros(1)
        values = {"mode": self.p["mode"], "accuracy_percent": f"{acc:.3f}", **{k: str(v) for k, v in c.items()},
                  "bad_messages": str(self.bad_messages), "latency_p50_us": f"{np.percentile(lat, 50):.1f}",
                  "latency_p99_us": f"{np.percentile(lat, 99):.1f}"}
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_status.publish(arr)

    def summary(self) -> str:
        c = self.stepper.counts
        return f"{c['steps']} steps, accuracy {self.stepper.accuracy:.2f}%, counts {c}, bad {self.bad_messages}"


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
