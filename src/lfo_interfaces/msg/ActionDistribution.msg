# The learner's prediction of the expert's next action: the full distribution p(Y_t | x_t, past), not only
# its argmax, so a consumer can score it (log-likelihood, calibration) or sample from it (control mode).

# stamp = the stamp of the scan (perception x_t) the prediction is for, so it pairs with that step's
# cmd_vel; frame_id is empty (an action has no frame).
std_msgs/Header header

# The action names, in the model's action order (e.g. up, down, left, right, stand); the same order as
# probabilities. Sent with every message so a bag is self-describing and a reader needs no model file.
string[] action_names

# p(Y_t = action_names[i] | x_t, past), one per action, summing to 1.
float64[] probabilities

# Index into action_names of the action the learner chose: the argmax when predicting, the sampled action
# in control mode (so it need not be the argmax).
uint32 chosen

# action_names[chosen], repeated so a human reading `ros2 topic echo` or a bag need not index.
string chosen_name
