"""The suite's shared fixtures (test/ros_testing.py) for every test directory: test/ and each
package's src/<package>/test/."""
pytest_plugins = ["ros_testing"]
