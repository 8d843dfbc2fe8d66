"""The gRPC shell: convert messages, call planner.planning.plan_regrasp, map errors to status codes.
The only package that imports grpc or the generated stubs."""
