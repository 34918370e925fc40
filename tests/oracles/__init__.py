"""Small Python references of the control core's equations, independent of the crate
(common/core/src/), which the tests compare it with within a stated tolerance. Nothing in the
product imports them: the product's one copy of each equation is the crate's."""
