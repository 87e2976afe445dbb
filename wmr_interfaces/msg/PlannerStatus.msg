# The planner's state (issue 22): latched on wmr/planner_status (reliable, transient local,
# depth 1), published on every plan, refusal, recovery, goal arrival and failure. Nav2's
# equivalent (nav2_msgs) is not on PyPI, so the project has its own.

# Stamp: when the planner decided (node clock); frame: the planning frame.
std_msgs/Header header

uint8 IDLE = 0          # no reference yet
uint8 PLANNED = 1       # a plan is in force (first plan, replan, recovery plan)
uint8 REFUSED = 2       # a requested plan or replan was refused; the last good plan is kept
uint8 RECOVERING = 3    # no plan exists from here: backing off before replanning
uint8 ARRIVED = 4       # the robot is within the goal tolerance of the plan's end
uint8 FAILED = 5        # no plan exists and recovery is exhausted
uint8 state

# Short machine key of the cause, for example "initial", "replan", "stall", "goal",
# "start_inside_obstacle", "solver_failed", "no_plan", "recovery"; empty when none.
string reason
# One line for people: what happened, with the numbers that matter.
string message
