# The learner's filtered belief over the expert's hidden internal state C_t after step t:
# p(C_t = c | x_1..t, y_1..t-1). Published once per step, next to the ActionDistribution of the same step.

# stamp = the stamp of the scan (perception x_t) of the step; frame_id is empty.
std_msgs/Header header

# p(C_t = labels[i] | past), one per hidden state, summing to 1. The number of states is the model's |C|
# (a mixture of restarts contributes one block of states per restart).
float64[] probabilities

# A name per hidden state, in the order of probabilities (e.g. c0, c1, ...). The states are learned, so the
# labels name them; they do not say what they mean.
string[] labels
