"""Planning: the CasADi NLP reference planner (Appendix C), the perturbation replanner
(Algorithm 1), nav_msgs/Path references and shortest grid paths."""
