# A density of importance phi over the domain (the paper's sensory function), on
# /coverage/density (reliable, transient local, depth 1): a constant part plus a mixture of
# Gaussians with full covariances, each of which may move.
#
#   phi(q, t) = constant + sum_k phi_k(q, t)       (coverage_msgs/GaussianComponent)
#
# Every agent, the visualizer, the recorder and the analysis use the density in force: a
# density takes effect at the first control tick whose time is >= header.stamp (a stamp in
# the past, or zero: at the next tick) and replaces every density received before it whose
# stamp is not earlier. A density that no robot can use (non-finite numbers, a covariance
# that is not positive definite, no mass inside the domain, another frame, a stamp more than
# the agents' density_horizon ahead of the clock) is rejected, logged and counted; the swarm
# keeps the density it had.

# header.stamp: the time from which the density is in force (sim time in a simulation, the
# robots' clock otherwise). header.frame_id: the world frame of the means, e.g. "world".
std_msgs/Header header

# How each Gaussian's norm is taken: "paper" (1 / (sigma sqrt(2 pi)), sigma = det(S)^(1/4),
# the paper's (46)-(47)), "pdf" (1 / (2 pi sqrt(det S)), each component integrates to its
# weight) or "none" (1). Empty means "paper".
string normalization

# The constant part of phi [density units], >= 0. A density with no component is uniform
# (then the constant must be > 0).
float64 constant

# The Gaussians (at most 256).
GaussianComponent[] components

# Authentication (docs/security.md): the operator's signature, so that no node without the
# team's key moves the swarm. sequence: the sender's counter, strictly increasing (its wall
# clock in microseconds since the Unix epoch, or one more than its previous message's). tag:
# the 16-byte BLAKE2b keyed with the team's key of the canonical bytes of every field above
# and the sequence, signed for the operator id 4294967295
# (coverage_agents/messages/auth.py). Both zero when the sender does not sign: a swarm with
# authentication then rejects it ("unsigned").
uint64 sequence
uint8[16] tag
